"""The contract between the robot side and the service: what both sides must agree on.

The robot PC (``robot_client``, no torch) and the service (``service``) import this
package and never each other. It holds the words (seam and crossing types, the decision
matrix's types, policies, step outcomes), the dataset format's file models and the
validated ``SegmentLabel``, the HTTP bodies the robot sends and reads, and the helpers
of versioned files (an atomic write, a load that names the file and the field). It
depends on pydantic and numpy only (import-linter contracts in ``pyproject.toml``).
"""

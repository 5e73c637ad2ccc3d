"""Grasping: the pair ``POST /v1/grasp`` answers with, from the SFEM's candidates and DMIM.

``candidates`` turns what the SFEM returns (or a request's JSON candidates) into the
contract's typed candidates, in one function, and keeps those on the cloth; ``field``
finds where a gripper can close on the image's garment; ``service`` runs the decision
(a DMIM policy on the candidates, or a mask baseline on the garment mask) and raises
``NoCandidatePair`` or ``CoverageInputError`` where the route answers 422.
"""

"""The shipped model folders, inside the built package as ``service.models``.

The folder stays at the top of the repository; ``pyproject.toml`` maps it into the wheel,
and ``service.resources.models_dir`` finds it at run time (the default of
``SIS_MODELS_DIR``).
"""

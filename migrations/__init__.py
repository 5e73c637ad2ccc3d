"""The Alembic migrations, shipped inside the built package as ``service.migrations``.

The folder stays at the top of the repository; ``pyproject.toml`` maps it into the wheel,
and ``service.resources.migrations_dir`` finds it at run time.
"""

"""The SFEM as the service serves it: the pipeline (``pipeline.py``) and the errors of
loading and running it (``runtime.py``), under the names the routes and tests import."""

from __future__ import annotations

from service.sfem.pipeline import ModelsNotLoaded, SeamDetector, SeamPipeline, SeamResult
from service.sfem.runtime import InvalidImage, ModelLoadError

__all__ = [
    "InvalidImage",
    "ModelLoadError",
    "ModelsNotLoaded",
    "SeamDetector",
    "SeamPipeline",
    "SeamResult",
]

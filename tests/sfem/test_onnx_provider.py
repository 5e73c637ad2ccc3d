"""Which onnxruntime execution provider serves the seam detectors (``SIS_SFEM_PROVIDER``).

This machine's onnxruntime may have no CUDA: the tests make it offer CUDA or not by
monkeypatching ``onnxruntime.get_available_providers``, and the session that then cannot
start CUDA is onnxruntime's own fallback, on real bytes.
"""

from __future__ import annotations

import logging

import onnxruntime
import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError

from service.api.app import create_app
from service.api.perception import pipeline_from_settings
from service.resources import models_dir
from service.settings import Settings
from service.sfem.loading import load_detector
from service.sfem.runtime import CPU_PROVIDER, CUDA_PROVIDER, onnx_providers

CPU_ONLY = [CPU_PROVIDER]
WITH_CUDA = ["TensorrtExecutionProvider", CUDA_PROVIDER, CPU_PROVIDER]


@pytest.fixture
def offers(monkeypatch):
    """Make onnxruntime offer these providers."""

    def offer(names: list[str]) -> None:
        monkeypatch.setattr(onnxruntime, "get_available_providers", lambda: list(names))

    return offer


def lines(caplog, text: str) -> list[str]:
    return [r.getMessage() for r in caplog.records if text in r.getMessage()]


def test_auto_and_cuda_take_cuda_when_onnxruntime_offers_it(offers, caplog):
    offers(WITH_CUDA)
    with caplog.at_level(logging.INFO):
        assert onnx_providers("auto") == (CUDA_PROVIDER, CPU_PROVIDER)
        assert onnx_providers("cuda") == (CUDA_PROVIDER, CPU_PROVIDER)
        assert onnx_providers("cpu") == (CPU_PROVIDER,)
    assert not lines(caplog, "SIS_SFEM_PROVIDER")


def test_without_cuda_the_cpu_serves_with_one_log_line(offers, caplog):
    offers(CPU_ONLY)
    with caplog.at_level(logging.INFO):
        assert onnx_providers("cuda") == (CPU_PROVIDER,)
    (line,) = caplog.records
    assert line.levelno == logging.WARNING and "SIS_SFEM_PROVIDER=cuda" in line.getMessage()
    assert "install sis[gpu]" in line.getMessage()
    caplog.clear()
    with caplog.at_level(logging.INFO):
        assert onnx_providers("auto") == (CPU_PROVIDER,)
    (line,) = caplog.records
    assert line.levelno == logging.INFO and "serving the seam detectors on the CPU" in line.message
    with pytest.raises(ValueError, match="unknown provider 'tpu'"):
        onnx_providers("tpu")  # type: ignore[arg-type]


def test_a_cuda_that_cannot_start_leaves_the_session_on_the_cpu(offers, caplog):
    if CUDA_PROVIDER in onnxruntime.get_available_providers():
        pytest.fail("this test needs an onnxruntime without CUDA (the CPU build of sis[service])")
    offers(WITH_CUDA)
    providers = onnx_providers("cuda")
    with caplog.at_level(logging.WARNING), pytest.warns(UserWarning, match="CUDAExecution"):
        detector = load_detector(models_dir() / "sle_scd1", 1, "float", providers)
    assert detector.provider == CPU_PROVIDER
    (line,) = lines(caplog, "could not start CUDAExecutionProvider")
    assert "serving it on CPUExecutionProvider" in line


def test_readyz_names_the_provider_and_the_service_logs_the_fallback_once(offers, caplog, tmp_path):
    offers(CPU_ONLY)
    settings = Settings(
        data_dir=tmp_path,
        sle_model="sle_scd1",
        scd1_model="sle_scd1",
        scd2_model="scd2",
        sfem_provider="cuda",
        onnx_threads=1,
    )
    with caplog.at_level(logging.INFO), TestClient(create_app(settings)) as client:
        body = client.get("/readyz").json()
    assert body["providers"] == {"sle": CPU_PROVIDER, "scd1": CPU_PROVIDER, "scd2": CPU_PROVIDER}
    assert len(lines(caplog, "SIS_SFEM_PROVIDER=cuda")) == 1


def test_the_provider_setting_is_checked(monkeypatch):
    monkeypatch.setenv("SIS_SFEM_PROVIDER", "gpu")
    with pytest.raises(ValidationError, match="sfem_provider"):
        Settings()


def test_on_cuda_a_folder_serves_its_float_network(offers, tmp_path):
    offers(WITH_CUDA)  # onnxruntime here cannot start it: the sessions end on the CPU
    settings = Settings(
        data_dir=tmp_path,
        sle_model="sle_scd1",
        scd1_model="sle_scd1",
        scd2_model="scd2",
        sfem_provider="cuda",
        sfem_precision="int8",
        onnx_threads=1,
    )
    with pytest.warns(UserWarning, match="CUDAExecution"):
        pipeline = pipeline_from_settings(settings)
    assert {d.onnx_file.name for d in pipeline.models.values()} == {"model.onnx"}
    cpu = Settings(**{**settings.model_dump(), "sfem_provider": "cpu"})
    assert {d.onnx_file.name for d in pipeline_from_settings(cpu).models.values()} == {
        "model-int8.onnx"
    }

"""The ``sis`` command line: serve on loopback, refuse an open bind, migrate."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import httpx
import pytest

from tests.conftest import free_port


def sis(*args, env=None, **kw):
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args],
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
        timeout=120,
        **kw,
    )


def test_serve_answers_healthz(tmp_path):
    port = free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "service.cli",
            "serve",
            "--port",
            str(port),
            "--data-dir",
            str(tmp_path),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                r = httpx.get(f"http://127.0.0.1:{port}/healthz", timeout=1)
                break
            except httpx.TransportError:
                assert proc.poll() is None, proc.stdout.read()
                assert time.monotonic() < deadline, "service did not start"
                time.sleep(0.2)
        assert r.status_code == 200 and r.json()["status"] == "ok"
        assert (tmp_path / "sis.sqlite3").exists()
    finally:
        proc.terminate()
        proc.wait(timeout=20)


@pytest.mark.slow
def test_serve_refuses_open_bind_without_keys(tmp_path):
    result = sis(
        "serve", "--host", "0.0.0.0", "--data-dir", str(tmp_path), env={"SIS_API_KEYS": ""}
    )
    assert result.returncode == 2 and "SIS_API_KEYS" in result.stderr


@pytest.mark.slow
def test_db_commands(tmp_path):
    assert sis("db", "upgrade", "--data-dir", str(tmp_path)).returncode == 0
    current = json.loads(sis("db", "current", "--data-dir", str(tmp_path)).stdout)
    assert current["current"] == current["head"]
    assert "consistent" in sis("db", "verify-matrix", "--data-dir", str(tmp_path)).stdout
    assert sis("db", "downgrade", "base", "--data-dir", str(tmp_path)).returncode == 0
    assert json.loads(sis("db", "current", "--data-dir", str(tmp_path)).stdout)["current"] is None


def test_a_bad_setting_is_named_without_a_traceback(tmp_path):
    result = sis("db", "current", "--data-dir", str(tmp_path), env={"SIS_SEGMENTATION": "bogus"})
    assert result.returncode == 2
    assert "invalid setting SIS_SEGMENTATION" in result.stderr and "Traceback" not in result.stderr

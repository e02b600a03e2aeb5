"""The C++ core builds and passes its own test on its own: no Python, no CUDA (cmake -S cpp)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

CPP = Path(__file__).resolve().parents[1] / "cpp"


@pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("c++") is None, reason="no cmake or C++ compiler")
def test_core_builds_standalone_and_passes_its_test(tmp_path):
    build = tmp_path / "build"
    gen = ["-G", "Ninja"] if shutil.which("ninja") else []
    subprocess.run(["cmake", "-S", str(CPP), "-B", str(build), *gen, "-DEGOGA_WITH_CUDA=OFF",
                    "-DEGOGA_BUILD_TESTS=ON", "-DCMAKE_BUILD_TYPE=Release"], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", str(build), "-j", "2"], check=True, capture_output=True)
    out = subprocess.run([str(build / "egoga_core_test")], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 passed, 0 failed" in out.stdout

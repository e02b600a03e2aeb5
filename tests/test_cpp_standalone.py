"""The C++ core on its own: no Python, no CUDA (cmake -S cpp). It builds and passes its own test, and
an outside CMake project uses it both ways the README gives: installed (find_package(egoga)) and as
a subdirectory, through the target egoga::core."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

CPP = Path(__file__).resolve().parents[1] / "cpp"

needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None or shutil.which("c++") is None,
                                 reason="no cmake or C++ compiler")

# An outside project: one down-looking camera over a floor, two frames, the motion between them.
CONSUMER_MAIN = r"""
#include <cmath>
#include <cstdio>
#include <vector>

#include <egoga/odometry.hpp>

int main() {
  egoga::OdometryConfig cfg;
  cfg.camera.width = 160;
  cfg.camera.height_px = 120;
  cfg.camera.fx = cfg.camera.fy = 200.0;
  cfg.camera.cx = 80.0;
  cfg.camera.cy = 60.0;
  cfg.camera.height = 2.0;  // 1 cm per pixel
  cfg.bev.mode = egoga::BevMode::kImage;
  cfg.device = egoga::Device::kCpu;
  std::vector<std::uint8_t> a(160 * 120), b(160 * 120);
  for (int r = 0; r < 120; ++r)
    for (int c = 0; c < 160; ++c) {
      const auto tex = [](double x, double y) {
        return static_cast<std::uint8_t>(128 + 50 * std::sin(9.1 * x + 1.3) * std::cos(7.3 * y) +
                                         40 * std::sin(4.2 * x - 5.7 * y));
      };
      const double x = (60 - r) * 0.01, y = (80 - c) * 0.01;
      a[r * 160 + c] = tex(x, y);
      b[r * 160 + c] = tex(x + 0.05, y);  // frame 2 is 5 cm further on
    }
  egoga::Odometry odo(cfg, {egoga::Motion{0.0f, 0.0f, 0.0f}});
  odo.register_frame(egoga::ImageView{a.data(), 160, 120, 160}, 0.0);
  const egoga::FrameResult r = odo.register_frame(egoga::ImageView{b.data(), 160, 120, 160}, 0.1);
  std::printf("dx %.4f dy %.4f\n", r.motion.dx, r.motion.dy);
  return std::fabs(r.motion.dx - 0.05) < 0.005 && std::fabs(r.motion.dy) < 0.005 ? 0 : 1;
}
"""


def _cmake(*args, cwd=None):
    out = subprocess.run(["cmake", *map(str, args)], capture_output=True, text=True, cwd=cwd)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    return out


def _gen():
    return ["-G", "Ninja"] if shutil.which("ninja") else []


def _consumer(root: Path, cmake_body: str) -> Path:
    root.mkdir(parents=True)
    (root / "main.cpp").write_text(CONSUMER_MAIN)
    (root / "CMakeLists.txt").write_text("cmake_minimum_required(VERSION 3.18)\nproject(consumer LANGUAGES CXX)\n"
                                         + cmake_body + "add_executable(consumer main.cpp)\n"
                                         "target_link_libraries(consumer PRIVATE egoga::core)\n")
    return root


@needs_cmake
def test_core_builds_standalone_passes_its_test_and_installs_a_cmake_package(tmp_path):
    build, prefix = tmp_path / "build", tmp_path / "prefix"
    _cmake("-S", CPP, "-B", build, *_gen(), "-DEGOGA_WITH_CUDA=OFF", "-DEGOGA_BUILD_TESTS=ON",
           "-DCMAKE_BUILD_TYPE=Release", f"-DCMAKE_INSTALL_PREFIX={prefix}")
    _cmake("--build", build, "-j", "2")
    out = subprocess.run([str(build / "egoga_core_test")], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "1 passed, 0 failed" in out.stdout
    _cmake("--install", build)
    assert (prefix / "include" / "egoga" / "odometry.hpp").is_file()
    config = next(prefix.glob("lib*/cmake/egoga/egogaConfig.cmake"))
    # find_package(egoga) from an outside project: the package brings its OpenMP dependency with it
    app = _consumer(tmp_path / "installed", "find_package(egoga 0.1 REQUIRED)\n")
    _cmake("-S", app, "-B", app / "build", *_gen(), f"-DCMAKE_PREFIX_PATH={prefix}", "-DCMAKE_BUILD_TYPE=Release")
    _cmake("--build", app / "build")
    run = subprocess.run([str(app / "build" / "consumer")], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr
    assert config.parent.joinpath("egogaConfigVersion.cmake").is_file()


@needs_cmake
@pytest.mark.skipif(shutil.which("nvcc") is None, reason="no CUDA toolkit")
def test_core_test_with_the_cuda_backend_on_a_gpu(tmp_path):
    """The C++ test built with the CUDA backend, where a device is usable: its CUDA part (two estimators'
    shared-memory limits, a failed cudaMalloc elsewhere, another current device) runs on the card."""
    import egoga

    if not egoga.has_cuda():
        pytest.skip("no usable CUDA device")
    build = tmp_path / "build"
    _cmake("-S", CPP, "-B", build, *_gen(), "-DEGOGA_WITH_CUDA=ON", "-DEGOGA_BUILD_TESTS=ON",
           "-DCMAKE_BUILD_TYPE=Release", "-DCMAKE_CUDA_ARCHITECTURES=native")
    _cmake("--build", build, "-j", "4")
    out = subprocess.run([str(build / "egoga_core_test")], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "cuda: checked on cuda:" in out.stdout and "1 passed, 0 failed" in out.stdout


@needs_cmake
def test_core_as_a_subdirectory_of_another_project(tmp_path):
    """add_subdirectory: the same egoga::core target, and the parent's build type left alone."""
    app = _consumer(tmp_path / "sub", f'add_subdirectory("{CPP.as_posix()}" egoga)\n')
    _cmake("-S", app, "-B", app / "build", *_gen(), "-DEGOGA_WITH_CUDA=OFF")
    cache = (app / "build" / "CMakeCache.txt").read_text()
    assert "CMAKE_BUILD_TYPE:STRING=Release" not in cache  # not forced into the parent's cache
    _cmake("--build", app / "build", "-j", "2")
    run = subprocess.run([str(app / "build" / "consumer")], capture_output=True, text=True)
    assert run.returncode == 0, run.stdout + run.stderr

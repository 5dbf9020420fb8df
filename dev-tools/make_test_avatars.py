"""Writes the browser tests' avatar files into tests/browser/avatars/ (see its README.md).

The avatars are built by tests/browser/avatars.py (numbers only, no third-party art) and
compressed by viewer/tools/compress.mjs with glTF Transform, meshoptimizer, Draco, sharp and
the Basis Universal encoder, all from the viewer's locked npm devDependencies.

    .venv/bin/python dev-tools/make_test_avatars.py [--out tests/browser/avatars]
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.browser import avatars  # noqa: E402

COMPRESS = ROOT / "viewer" / "tools" / "compress.mjs"
NODE = shutil.which("node") or "/usr/bin/node"


def compress(source: Path, out: Path, *methods: str) -> None:
    """Runs the compression steps in order, each on the previous one's output."""
    current = source
    for i, method in enumerate(methods):
        target = out if i == len(methods) - 1 else out.with_suffix(f".{method}.tmp")
        subprocess.run(  # noqa: S603 - our own script on our own files
            [NODE, str(COMPRESS), str(current), str(target), method], check=True, cwd=ROOT
        )
        if current != source:
            current.unlink()
        current = target


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "tests" / "browser" / "avatars")
    args = parser.parse_args()
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        rpm = Path(tmp) / "rpm.glb"
        rpm.write_bytes(avatars.humanoid("rpm", textured=True))
        vrm1 = Path(tmp) / "vroid_v1.vrm"
        vrm1.write_bytes(avatars.humanoid("vroid", "1", textured=True))
        compress(rpm, out / "rpm_meshopt.glb", "meshopt")
        compress(rpm, out / "rpm_draco.glb", "draco")
        compress(rpm, out / "rpm_webp.glb", "webp", "meshopt")
        compress(rpm, out / "rpm_ktx2.glb", "ktx2", "meshopt")
        compress(vrm1, out / "vroid_v1_meshopt.vrm", "meshopt")
    (out / "vroid_v0.vrm").write_bytes(avatars.humanoid("vroid", "0", textured=True))
    for path in sorted(out.glob("*.*")):
        if path.suffix in (".glb", ".vrm"):
            print(f"{path.relative_to(ROOT)}: {path.stat().st_size} bytes")  # noqa: T201


if __name__ == "__main__":
    main()

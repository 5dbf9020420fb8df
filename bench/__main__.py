"""``python -m bench [AREA ...] [--quick]``: run benchmarks and write docs/BENCHMARKS.md.

Each module ``bench/bench_<area>.py`` defines ``TITLE`` and ``run(quick: bool) -> str`` (a Markdown
section with its own tables). Sections are written to ``docs/benchmarks/<area>.md`` and joined,
under a header naming the machine, versions and date, into ``docs/BENCHMARKS.md``. Running one
area rewrites only its section and rebuilds the joined file.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import os
import pkgutil
import platform
import sys
from importlib import metadata
from pathlib import Path

import bench

ROOT = Path(__file__).resolve().parents[1]
SECTIONS = ROOT / "docs" / "benchmarks"
PACKAGES = ("numpy", "scikit-learn", "praat-parselmouth", "moderngl", "websockets", "aiomqtt")


def machine_header() -> str:
    versions = []
    for name in PACKAGES:
        try:
            versions.append(f"{name} {metadata.version(name)}")
        except metadata.PackageNotFoundError:
            versions.append(f"{name} (absent)")
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        "# Benchmarks\n\n"
        "Written by `make bench` (`python -m bench`); each section names its date and machine.\n"
        "Figures are medians unless a column says otherwise; ratios compare against a peer\n"
        "measured in the same run on the same machine.\n\n"
        f"- Last full header: {dt.date.today().isoformat()}, {cpu}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, {platform.system()} {platform.release()}\n"
        f"- Versions: {', '.join(versions)}\n"
    )


def main() -> int:
    parser = argparse.ArgumentParser(prog="python -m bench")
    parser.add_argument("areas", nargs="*", help="areas to run (default: all)")
    parser.add_argument("--quick", action="store_true", help="small sizes, for a smoke run")
    parser.add_argument(
        "--join-only", action="store_true", help="rebuild docs/BENCHMARKS.md from the sections"
    )
    parser.add_argument(
        "--minutes",
        type=float,
        help="length of the timed runs (soak-like areas such as chaos), in minutes",
    )
    args = parser.parse_args()
    if args.minutes is not None:
        os.environ["EMOMORPH_BENCH_MINUTES"] = str(args.minutes)
    available = sorted(
        info.name.removeprefix("bench_")
        for info in pkgutil.iter_modules(bench.__path__)
        if info.name.startswith("bench_")
    )
    areas = [] if args.join_only else (args.areas or available)
    SECTIONS.mkdir(parents=True, exist_ok=True)
    for area in areas:
        if area not in available:
            print(f"unknown area {area}; available: {', '.join(available)}", file=sys.stderr)
            return 2
        mod = importlib.import_module(f"bench.bench_{area}")
        print(f"== {area}: {mod.TITLE}", flush=True)
        stamp = f"_Measured {dt.datetime.now().isoformat(timespec='minutes')}._\n\n"
        text = f"## {mod.TITLE}\n\n{stamp}{mod.run(args.quick).strip()}\n"
        (SECTIONS / f"{area}.md").write_text(text)
    parts = [machine_header()]
    parts += [p.read_text() for p in sorted(SECTIONS.glob("*.md"))]
    (ROOT / "docs" / "BENCHMARKS.md").write_text("\n".join(parts))
    print(f"wrote {ROOT / 'docs' / 'BENCHMARKS.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What several benchmarks share: where the corpora are, and a stream core's stand-ins."""

from __future__ import annotations

import os
from pathlib import Path

from agent_bridge.inputs.mqtt import AnalyzeSamples

ROOT = Path(__file__).resolve().parents[1]
#: The shared corpora (``$EMOMORPH_DATA``, else ``../shared/data`` beside the checkout).
DATA = Path(os.environ.get("EMOMORPH_DATA", ROOT.parent / "shared" / "data"))
RAVDESS = DATA / "ravdess"


class NoLooks:
    """Admission that refuses every look, so a stream core runs only its envelope and lips."""

    def try_admit(self, agent: str) -> bool:
        del agent
        return False

    def admit(self, job: AnalyzeSamples) -> None:
        del job

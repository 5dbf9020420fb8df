"""Source checks behind docs/SECURITY.md: untrusted data is only ever parsed, never run."""

from __future__ import annotations

import re

from tests.conftest import ROOT

PACKAGES = ("schemas", "predictor", "morph_gpu", "agent_bridge")
#: Calls that turn data into code or hand it to a shell.
FORBIDDEN = {
    "eval": re.compile(r"(?<![\w.])eval\("),
    "exec": re.compile(r"(?<![\w.])exec\("),
    "__import__": re.compile(r"__import__\("),
    "yaml.load": re.compile(r"yaml\.(unsafe_)?load\("),
    "shell=True": re.compile(r"shell\s*=\s*True"),
    "os.system": re.compile(r"os\.(system|popen)\("),
    "torch.load": re.compile(r"torch\.load\("),
    "np.load with pickle": re.compile(r"allow_pickle\s*=\s*True"),
    "pickle.loads": re.compile(r"\b(c?pickle|dill|joblib)\.loads?\("),
}


def test_no_code_from_data() -> None:
    """No module evaluates text, loads YAML unsafely, unpickles, or starts a shell."""
    offences = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            text = path.read_text()
            offences += [
                f"{path.relative_to(ROOT)}: {name}"
                for name, pattern in FORBIDDEN.items()
                if pattern.search(text)
            ]
    assert offences == []


def test_model_files_are_not_pickles() -> None:
    """Every model file shipped in the packages is an .npz/.json pair, never a pickle."""
    shipped = [p for pkg in PACKAGES for p in (ROOT / pkg).rglob("*") if p.is_file()]
    suspicious = [
        p.relative_to(ROOT)
        for p in shipped
        if p.suffix in (".pkl", ".pickle", ".joblib", ".sav", ".pt", ".pth")
    ]
    assert suspicious == []
    for npz in (p for p in shipped if p.suffix == ".npz"):
        # An .npy member that pickles starts its header with an object dtype ('|O').
        data = npz.read_bytes()
        assert b"'descr': '|O'" not in data, npz.relative_to(ROOT)

"""No pickle anywhere: walk the AST of every module of the packages (and bench/) and fail on a pickle-family
import, pandas-style *_pickle calls, torch.load without weights_only=True, or allow_pickle=True (np.load / np.save).
The checker is tested on bad snippets first, so a silent walker cannot pass."""
import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("nav_common", "nav_learner", "nav_actors", "bench")
BANNED_MODULES = {"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "joblib", "shelve", "marshal", "pickletools"}


def _literal(kw: ast.keyword, value) -> bool:
    return isinstance(kw.value, ast.Constant) and kw.value.value is value


def problems(source: str, name: str = "<src>") -> list[str]:
    tree, out = ast.parse(source, name), []
    torch_load_names = {"torch.load"}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [f"{name}:{node.lineno} imports {a.name}" for a in node.names if a.name.split(".")[0] in BANNED_MODULES]
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module.split(".")[0] in BANNED_MODULES:
                out.append(f"{name}:{node.lineno} imports from {node.module}")
            if node.module == "torch":
                torch_load_names |= {a.asname or a.name for a in node.names if a.name == "load"}
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        dotted = (f"{f.value.id}.{f.attr}" if isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name)
                  else f.id if isinstance(f, ast.Name) else getattr(f, "attr", ""))
        kws = {k.arg: k for k in node.keywords}
        if None in kws:  # **kwargs: what it passes cannot be checked
            if dotted in torch_load_names or dotted.endswith(("np.load", "numpy.load")):
                out.append(f"{name}:{node.lineno} {dotted}(**...) cannot be checked for pickle")
        if dotted in torch_load_names and not ("weights_only" in kws and _literal(kws["weights_only"], True)):
            out.append(f"{name}:{node.lineno} {dotted} without weights_only=True")
        if "allow_pickle" in kws and not _literal(kws["allow_pickle"], False):
            out.append(f"{name}:{node.lineno} {dotted} with allow_pickle other than False")
        if dotted.split(".")[-1] in ("read_pickle", "to_pickle"):
            out.append(f"{name}:{node.lineno} {dotted}")
    return out


@pytest.mark.parametrize("bad", [
    "import pickle", "import cloudpickle as cp", "from pickle import loads", "import torch\ntorch.load('x')",
    "import torch\ntorch.load('x', weights_only=False)", "from torch import load\nload('x', map_location='cpu')",
    "import numpy as np\nnp.load('x', allow_pickle=True)", "import numpy as np\nnp.save('x', a, allow_pickle=True)",
    "df.to_pickle('x')", "import torch\ntorch.load(**kw)"])
def test_checker_catches(bad):
    assert problems(bad), bad


def test_checker_passes_the_safe_forms():
    assert not problems("import torch, numpy as np\ntorch.load(p, map_location='cpu', weights_only=True)\n"
                        "np.load(p, allow_pickle=False)\nnp.load(p)\nimport multiprocessing")


def test_no_pickle_in_any_module():
    files = [p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))]
    assert len(files) > 30  # the walk really saw the code base
    found = [msg for p in files for msg in problems(p.read_text(), str(p.relative_to(ROOT)))]
    assert not found, "\n".join(found)

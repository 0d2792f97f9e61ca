"""deploy/ linted as CI runs it (the `test` extra installs the three linters; each is an offline binary or ships
its schemas): shellcheck on every shell script of the repository, hadolint on the Dockerfile, and the Kubernetes
manifests (plus the Secret make-k8s-secret writes) against the API schemas, strictly (an unknown field fails)."""
import json
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"


def tracked(pattern: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", pattern], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    return [ROOT / x for x in out.split()]


def shell_scripts() -> list[Path]:
    """Every tracked file that starts with a bash/sh shebang (the sbatch files, .ci/run, ...)."""
    found = []
    for f in tracked("*"):
        if f.is_file() and not f.suffix == ".py":
            with open(f, "rb") as fh:
                head = fh.readline(64)
            if head.startswith(b"#!") and (b"bash" in head or head.rstrip().endswith(b"/sh")):
                found.append(f)
    return found


def tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.fail(f"{name} is not installed: pip install -e '.[test]' (it is in the test extra)")
    return path


def test_shellcheck_every_shell_script():
    scripts = shell_scripts()
    assert {DEPLOY / "slurm" / "learner.sbatch", DEPLOY / "slurm" / "actors.sbatch", ROOT / ".ci" / "run"} <= set(scripts)
    p = subprocess.run([tool("shellcheck"), "--severity=info", "--shell=bash", *map(str, scripts)],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


def test_hadolint_dockerfile():
    p = subprocess.run([tool("hadolint"), "--no-color", str(DEPLOY / "Dockerfile")], capture_output=True, text=True)
    assert p.returncode == 0, p.stdout + p.stderr


def k8s_documents():
    yaml = pytest.importorskip("yaml", reason="PyYAML is in the test extras")
    for f in sorted((DEPLOY / "k8s").glob("*.yaml")):
        for d in yaml.safe_load_all(f.read_text()):
            if d:
                yield f.name, d


def test_k8s_manifests_match_the_api_schemas(tmp_path):
    kv = pytest.importorskip("kubernetes_validate", reason="kubernetes-validate is in the test extras")
    from nav_common.transport.security import main as security_main

    docs = list(k8s_documents())
    assert len(docs) >= 6
    secret = tmp_path / "secret.json"
    assert security_main(["make-k8s-secret", str(secret)]) == 0
    docs.append(("make-k8s-secret", json.loads(secret.read_text())))
    version = kv.latest_version()  # the schemas ship in the package: no network
    for name, d in docs:
        try:
            kv.validate(d, version, strict=True)
        except kv.ValidationError as e:
            raise AssertionError(f"{name}: {d['kind']}/{d['metadata']['name']}: {e.message} at "
                                 f"{'/'.join(map(str, e.path))}") from None


def test_the_schema_check_rejects_a_misspelt_field():
    """The check above can fail: a typo'd field under strict validation is an error."""
    kv = pytest.importorskip("kubernetes_validate", reason="kubernetes-validate is in the test extras")
    name, job = next((n, d) for n, d in k8s_documents() if d["kind"] == "Job")
    job["spec"]["template"]["spec"]["restartPolicyy"] = "OnFailure"
    with pytest.raises(kv.ValidationError):
        kv.validate(job, kv.latest_version(), strict=True)

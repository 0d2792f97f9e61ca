"""deploy/slurm, deploy/k8s and deploy/Dockerfile, checked as far as this machine allows: the YAML parses, every
navfleet command they run is a console script of pyproject.toml whose parser accepts exactly those flags, the
NAVFLEET_* variables they pass are ones that command reads (and it does read them), and the Dockerfile installs
the way the README says."""
import importlib
import re
import shlex
import tomllib
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml", reason="PyYAML is in the test extras: pip install -e '.[test]'")

from nav_common.cli import env as envvars  # noqa: E402
from nav_common.cli.errors import UsageError, _one_line_argparse  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
C, R, Z = envvars.CONNECT, envvars.RUN, envvars.ZENOH_CONFIG
READS = {"nav-actor": {C, R, Z}, "nav-eval": {C, R, Z}, "nav-router": {C, Z}, "nav-learner": {R, Z}, "nav-dataset": set()}


# The launch files ask for a GPU only where it is used (--device cuda on the learner, cpu on the actors). This
# machine has none, and the parser refuses a device torch cannot see (one line at start-up, the behaviour a user
# wants): the spelling is checked here, then the flag is parsed as --device cpu.
DEVICES = {"cpu", "cuda"}


def cpu_for_cuda(cmd: str, argv: list[str]) -> list[str]:
    out = list(argv)
    for i, a in enumerate(out[:-1]):
        if a == "--device":
            assert out[i + 1] in DEVICES, f"{cmd} --device {out[i + 1]}"
            out[i + 1] = "cpu"
    return out


def parse_flags(cmd: str, argv: list[str]) -> None:
    """The command's own parser on argv (UsageError on an unknown flag or a bad value)."""
    argv = cpu_for_cuda(cmd, argv)
    with _one_line_argparse():
        if cmd == "nav-learner":
            from nav_learner.service_config import parse_args
            parse_args(argv)
        elif cmd == "nav-actor":
            from nav_actors.main import parser
            parser().parse_args(argv)
        elif cmd == "nav-eval":
            from nav_common.evaluation.cli import parser
            parser().parse_args(argv)
        elif cmd == "nav-router":
            from nav_common.cli.router import parser
            parser().parse_args(argv)
        elif cmd == "nav-dataset":
            from nav_common.cli.dataset import parser
            parser().parse_args(argv)
        else:
            raise AssertionError(f"no parser known for {cmd}")


def shell_commands(script: str) -> list[list[str]]:
    """navfleet command lines in a shell script: continuations joined, comments, $(...) substitutions and
    `VAR=value` prefixes dropped, variables replaced by 1 (a value every flag here accepts)."""
    text = re.sub(r"\\\n", " ", script)
    text = "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))
    text = re.sub(r"\$\(\([^)]*\)\)|\$\([^()]*\s[^()]*\)", "", text)  # $((arith)), $(command with spaces)
    text = re.sub(r"\$\(\w+\)|\$\{\w+(?::?-[^}]*)?\}|\$\w+", "1", text)
    out = []
    for seg in re.split(r"&&|\|\||;|\n|&|\|", text):
        try:
            toks = shlex.split(seg, comments=True) if seg.strip() else []
        except ValueError:  # a quoted message or sed program cut at a ';' or '|': no navfleet command there
            assert not re.search(r"(^|\s)nav-[a-z]+\s", seg), seg
            continue
        while toks and (toks[0] == "exec" or re.match(r"^\w+=", toks[0])):
            toks = toks[1:]
        if toks and toks[0].startswith("nav-"):
            out.append(toks)
    return out


def exported(script: str) -> set[str]:
    return set(re.findall(r"^\s*export\s+(NAVFLEET_\w+)", script, re.M))


def inline_env(script: str, cmd: str) -> set[str]:
    """NAVFLEET_* set on the same line as `cmd` (VAR=value cmd ...)."""
    found = set()
    for line in script.splitlines():
        m = re.match(r"^\s*((?:\w+=\S+\s+)+)" + re.escape(cmd) + r"\b", line)
        if m:
            found |= {v for v in re.findall(r"(NAVFLEET_\w+)=", m.group(1))}
    return found


def scripts() -> dict[str, str]:
    return tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]


def check_command(toks: list[str], passed: set[str], where: str) -> None:
    cmd, argv = toks[0], toks[1:]
    entry = scripts().get(cmd)
    assert entry, f"{where}: {cmd} is not a console script in pyproject.toml"
    mod, fn = entry.split(":")
    assert callable(getattr(importlib.import_module(mod), fn)), f"{where}: {entry}"
    try:
        parse_flags(cmd, argv)
    except (UsageError, ValueError) as e:
        raise AssertionError(f"{where}: {' '.join(toks)}: {e}") from None
    navfleet = {v for v in passed if v.startswith("NAVFLEET_")}
    assert navfleet <= READS[cmd], f"{where}: {cmd} is passed {navfleet - READS[cmd]} but does not read it"


def k8s_docs():
    docs = []
    for f in sorted((DEPLOY / "k8s").glob("*.yaml")):
        docs += [(f.name, d) for d in yaml.safe_load_all(f.read_text()) if d]
    return docs


def test_k8s_manifests_parse_and_run_real_commands_with_env_they_read():
    docs = k8s_docs()
    kinds = {(d["kind"], d["metadata"]["name"]) for _, d in docs}
    # a finite run: learner and actors are Jobs (a finished Deployment would restart forever)
    assert {("Job", "nav-learner"), ("Service", "nav-learner"), ("Job", "nav-actor"),
            ("Deployment", "nav-eval"), ("PersistentVolumeClaim", "navfleet-runs")} <= kinds
    cmaps = {d["metadata"]["name"]: d["data"] for _, d in docs if d["kind"] == "ConfigMap"}
    service = next(d for _, d in docs if d["kind"] == "Service")
    assert cmaps["navfleet"][C] == f"tcp/{service['metadata']['name']}:{service['spec']['ports'][0]['port']}"
    seen = set()
    for fname, d in docs:
        if d["kind"] not in ("Deployment", "Job"):
            continue
        spec = d["spec"]["template"]["spec"]
        for c in spec.get("initContainers", []) + spec["containers"]:
            env = {e["name"] for e in c.get("env", [])}
            for ref in c.get("envFrom", []):
                env |= set(cmaps[ref["configMapRef"]["name"]])
            line = c.get("command", []) + c.get("args", [])
            if line[:2] in (["sh", "-c"], ["bash", "-c"]):
                cmds = shell_commands(line[2])
            else:
                for ref in re.findall(r"\$\((\w+)\)", " ".join(line)):
                    assert ref in env, f"{fname}: $({ref}) is not defined in the container's env"
                cmds = [[re.sub(r"\$\(\w+\)", "1", t) for t in line]]
            if c["name"] == "wait-for-run":  # a shell loop only (checked in the test below)
                continue
            assert cmds, f"{fname}/{c['name']}: no navfleet command"
            for toks in cmds:
                check_command(toks, env, f"{fname}/{c['name']}")
                seen.add(toks[0])
    assert {"nav-learner", "nav-actor", "nav-eval", "nav-dataset"} <= seen


def pod(name: str) -> dict:
    return next(d for _, d in k8s_docs() if d["metadata"]["name"] == name and d["kind"] != "Service")["spec"][
        "template"]["spec"]


def test_k8s_resume_dataset_guard_readiness_and_secret():
    learner = pod("nav-learner")
    c = learner["containers"][0]
    line = " ".join(c["args"])
    assert "--service.resume auto" in line and "checkpoints" not in line  # keyed on a checkpoint file (resume.py)
    assert "test -f /runs/data/dataset.json" in learner["initContainers"][0]["command"][-1]
    assert c["readinessProbe"]["tcpSocket"]["port"] in ("zenoh", 7447)
    assert learner["restartPolicy"] == "OnFailure"
    for name, f in (("nav-learner", "learner-router.json5"), ("nav-actor", "actor.json5"),
                    ("nav-eval", "evaluator.json5")):
        spec = pod(name)
        vols = {v["name"]: v for v in spec["volumes"]}
        mount = next(m for m in spec["containers"][0]["volumeMounts"] if vols[m["name"]].get("secret"))
        assert vols[mount["name"]]["secret"]["secretName"] == "navfleet-zenoh"
        assert f"{mount['mountPath']}/{f}" in " ".join(spec["containers"][0]["args"])
    wait = pod("nav-eval")["initContainers"][0]["command"][-1]
    assert "until test -d" in wait and "$NAVFLEET_RUN" in wait  # no crash loop before the learner made it
    assert "nvidia.com/gpu" in str(learner["containers"][0]["resources"])
    # a GPU learner needs the CUDA-torch image (the CPU one would refuse --device cuda at start); actors stay CPU
    assert "--device cuda" in line and c["image"] == "navfleet:gpu"
    assert "gpu" not in str(pod("nav-actor")) and "--device cpu" in " ".join(pod("nav-actor")["containers"][0]["args"])
    assert pod("nav-actor")["containers"][0]["image"] == "navfleet:latest"


def test_slurm_scripts_run_real_commands_with_env_they_read():
    learner = (DEPLOY / "slurm" / "learner.sbatch").read_text()
    actors = (DEPLOY / "slurm" / "actors.sbatch").read_text()
    exports = set(re.findall(r"--export=\"?ALL((?:,\w+=[^,\s\"]+)+)", learner)[0].replace(",", " ").split())
    to_actors = {x.split("=")[0] for x in exports}
    assert C in to_actors, "the actor array must get the router address by environment"
    seen = []
    for name, text, extra in (("learner.sbatch", learner, set()), ("actors.sbatch", actors, to_actors)):
        assert text.startswith("#!/bin/bash\n") and "#SBATCH" in text
        cmds = shell_commands(text)
        for toks in cmds:
            check_command(toks, inline_env(text, toks[0]) | extra, name)
            seen.append((name, toks[0]))
        for var in exported(text):  # an export reaches every command of the script: one of them must read it
            assert any(var in READS[t[0]] for t in cmds), f"{name}: exports {var}, which no command reads"
    assert ("learner.sbatch", "nav-learner") in seen and ("actors.sbatch", "nav-actor") in seen
    assert ("learner.sbatch", "nav-eval") in seen
    assert "actors.sbatch" in learner  # the learner job submits the actor array


def test_the_variables_are_really_read(monkeypatch):
    from nav_actors.main import parser as actor_parser
    from nav_common.cli.router import parse as router_parse
    from nav_common.errors import EvalError
    from nav_common.evaluation.cli import run as eval_run
    from nav_learner.service_config import parse_args

    monkeypatch.setenv(C, "tcp/10.9.9.9:7447")
    monkeypatch.setenv(R, "envrun")
    monkeypatch.setenv(Z, "/some/file.json5")
    a = actor_parser().parse_args([])
    assert (a.connect, a.run, a.zenoh_config) == ("tcp/10.9.9.9:7447", "envrun", "/some/file.json5")
    assert actor_parser().parse_args(["--run", "flagrun"]).run == "flagrun"  # a flag wins
    r = router_parse([])
    assert (r.connect, r.zenoh_config) == (["tcp/10.9.9.9:7447"], "/some/file.json5")
    _, svc = parse_args([])
    assert (svc.run, svc.zenoh_config, svc.connect) == ("envrun", "/some/file.json5", None)  # never CONNECT
    assert parse_args(["--service.run", "flagrun"])[1].run == "flagrun"
    monkeypatch.delenv(R)
    with pytest.raises(EvalError, match="need --run"):  # it read NAVFLEET_CONNECT (and only with --watch)
        eval_run(["--dataset", "/nonexistent", "--split", "seen_pairs", "--watch", "/tmp/x"])
    monkeypatch.setenv(R, "envrun")
    with pytest.raises(Exception) as e:  # past the connect/run checks: it fails on the dataset
        eval_run(["--dataset", "/nonexistent", "--split", "seen_pairs", "--watch", "/tmp/x"])
    assert "--run" not in str(e.value) and "--connect" not in str(e.value)


def test_dockerfile_installs_as_the_readme_does():
    """The README's torch pin, then the project with its test extra; dependencies in a layer before the code
    (COPY . . after the torch install), CPU torch by default, not root; .dockerignore keeps venvs/runs/data out."""
    readme = (ROOT / "README.md").read_text()
    setup = next(line for line in readme.splitlines() if line.startswith("python3 -m venv"))
    pin = re.search(r"pip install torch==([\d.]+)", setup).group(1)
    text = (DEPLOY / "Dockerfile").read_text()
    docker = re.sub(r"\\\n\s*", " ", text)
    assert re.search(r"^FROM python:3\.1[0-9]", docker, re.M)  # the README needs Python >= 3.10
    assert f"ARG TORCH_VERSION={pin}" in docker and '"torch==$TORCH_VERSION"' in docker
    assert "ARG TORCH_INDEX=https://download.pytorch.org/whl/cpu" in docker
    lines = docker.splitlines()
    at = {k: next(i for i, x in enumerate(lines) if x.startswith(k)) for k in ("COPY . .", "USER ")}
    torch_line = next(i for i, x in enumerate(lines) if "torch==" in x and x.startswith("RUN"))
    assert torch_line < at["COPY . ."] < at["USER "], "dependencies first, then the code, then drop root"
    assert "pip install --no-deps -e '.[test]'" in docker and not re.search(r"^USER (root|0)\b", docker, re.M)
    ignored = (ROOT / ".dockerignore").read_text().split()
    assert {".venv", "runs", "data", ".git"} <= set(ignored)


def test_eval_drain_step_ignores_an_exported_run_id_without_a_router(monkeypatch):
    """learner.sbatch exports NAVFLEET_RUN and, after the learner, runs nav-eval --watch without a router: the
    exported run id alone must not be refused as '--run needs --connect'."""
    from nav_common.evaluation.cli import run as eval_run

    monkeypatch.delenv(C, raising=False)
    monkeypatch.delenv(Z, raising=False)
    monkeypatch.setenv(R, "envrun")
    with pytest.raises(Exception) as e:  # past the connect/run checks: it fails on the dataset
        eval_run(["--dataset", "/nonexistent", "--split", "seen_pairs", "--watch", "/tmp/x", "--exit-when-idle", "0"])
    assert "--run" not in str(e.value) and "/nonexistent" in str(e.value)

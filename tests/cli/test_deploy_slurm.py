"""deploy/slurm/*.sbatch run by bash as slurmd runs them (a copy in a spool folder, SLURM_* in the environment)
with stub sbatch / scontrol / nav-* commands on PATH that record what would run: the actor array is submitted
from the real deploy/slurm path, the run folder exists before the evaluator starts, the learner resumes
automatically and gets the allocation's threads, the evaluator is drained (not slept on) after the learner, and
USR1 (the time limit near) stops the learner and requeues the job. The real commands' flags are checked against
their parsers in test_deploy_launch.py; what --service.resume auto does with the folder is tested below."""
import os
import shlex
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SLURM = ROOT / "deploy" / "slurm"

STUB = r"""#!/bin/bash
# records its name, argv and whether its --watch / --service.out folder exists
name=$(basename "$0")
line="$name"
for a in "$@"; do line="$line $(printf '%q' "$a")"; done
prev=
for a in "$@"; do
  if [ "$prev" = --watch ]; then line="$line #watch-exists=$([ -d "$a" ] && echo 1 || echo 0)"; fi
  prev=$a
done
echo "$line" >> "$STUB_LOG"
case "$name" in
  scontrol)
    if [ "$1 $2" = "show job" ]; then echo "JobId=$3 JobName=navfleet-learner"; echo "   Command=$STUB_REAL_SCRIPT"; fi ;;
  nav-dataset) mkdir -p "$STUB_DATA" && echo '{}' > "$STUB_DATA/dataset.json" ;;
  nav-eval)
    case " $* " in *" --exit-when-idle "*) exit 0 ;; esac
    trap 'echo "nav-eval TERM" >> "$STUB_LOG"; exit 0' TERM
    while :; do sleep 0.05; done ;;
  nav-learner)
    if [ -n "${STUB_PREEMPT:-}" ]; then
      trap 'echo "nav-learner TERM" >> "$STUB_LOG"; exit 0' TERM
      kill -USR1 "$PPID"              # slurmd's --signal=B:USR1@90 reaches the batch shell
      while :; do sleep 0.05; done
    fi ;;
esac
exit 0
"""


def run_batch(tmp_path, name="learner.sbatch", **env):
    """The script copied to a spool folder (as slurmd does) and run from a submit folder; the recorded calls."""
    stubs, spool, submit = tmp_path / "bin", tmp_path / "spool" / "job42", tmp_path / "submit"
    for d in (stubs, spool, submit):
        d.mkdir(parents=True, exist_ok=True)
    for cmd in ("sbatch", "scontrol", "nav-dataset", "nav-eval", "nav-learner", "nav-actor"):
        (stubs / cmd).write_text(STUB)
        (stubs / cmd).chmod(0o755)
    shutil.copy(SLURM / name, spool / "slurm_script")
    log = tmp_path / "calls.log"
    log.write_text("")
    full = {"PATH": f"{stubs}:{os.environ['PATH']}", "HOME": str(tmp_path), "STUB_LOG": str(log),
            "STUB_REAL_SCRIPT": str(SLURM / name), "STUB_DATA": str(submit / "data" / "pointnav"),
            "SLURM_JOB_ID": "42", "SLURM_CPUS_PER_TASK": "8", "SLURM_SUBMIT_DIR": str(submit),
            "SLURM_ARRAY_TASK_ID": "3", **env}
    p = subprocess.run(["bash", str(spool / "slurm_script")], cwd=submit, env=full, capture_output=True,
                       text=True, timeout=60)
    calls = [shlex.split(x.split(" #")[0]) + [x.split(" #")[1]] if " #" in x else shlex.split(x)
             for x in log.read_text().splitlines()]
    return p, calls, submit


def first(calls, name):
    return next(c for c in calls if c[0] == name)


def flag(argv, name):
    return argv[argv.index(name) + 1]


def test_header_asks_for_the_signal_and_requeue_and_a_gpu_only_for_the_learner():
    learner, actors = (SLURM / "learner.sbatch").read_text(), (SLURM / "actors.sbatch").read_text()
    assert "#SBATCH --signal=B:USR1@90" in learner and "#SBATCH --requeue" in learner
    assert "#SBATCH --gres=gpu" in learner and "#SBATCH --gres" not in actors


def test_learner_job_from_the_spool_copy_submits_the_real_actor_script(tmp_path):
    p, calls, submit = run_batch(tmp_path)
    assert p.returncode == 0, p.stderr
    names = [c[0] for c in calls]
    sb = first(calls, "sbatch")
    assert Path(sb[-1]) == SLURM / "actors.sbatch"  # not the spool folder's (absent) actors.sbatch
    export = next(a for a in sb if a.startswith("--export="))
    assert "NAVFLEET_CONNECT=tcp/" in export and ":7447" in export and "NAVFLEET_RUN=ppo-42" in export
    assert "--array=0-7" in sb
    assert "nav-dataset" in names  # no dataset.json yet: built
    ev = first(calls, "nav-eval")
    assert ev[-1] == "watch-exists=1", "the evaluator started before the run folder existed"
    assert flag(ev, "--watch") == str(submit / "runs" / "ppo-42")
    lr = first(calls, "nav-learner")
    assert flag(lr, "--service.resume") == "auto" and flag(lr, "--service.out") == str(submit / "runs" / "ppo-42")
    assert flag(lr, "--torch_threads") == "6"  # 8 CPUs of the allocation, 2 left to the evaluator's workers
    assert flag(lr, "--device") == "cuda"
    # after the learner: the watching evaluator is stopped and the rest is evaluated to the end, then exit
    assert names.index("nav-learner") < names.index("nav-eval", names.index("nav-learner"))
    drain = [c for c in calls if c[0] == "nav-eval" and "--exit-when-idle" in c]
    assert len(drain) == 1 and flag(drain[0], "--exit-when-idle") == "0"
    assert not any(c[:2] == ["scontrol", "requeue"] for c in calls)


def test_an_existing_dataset_is_not_rebuilt(tmp_path):
    data = tmp_path / "submit" / "data" / "pointnav"
    data.mkdir(parents=True)
    (data / "dataset.json").write_text("{}")
    p, calls, _ = run_batch(tmp_path)
    assert p.returncode == 0, p.stderr
    assert "nav-dataset" not in [c[0] for c in calls]


def test_usr1_checkpoints_and_requeues_with_the_same_run(tmp_path):
    p, calls, submit = run_batch(tmp_path, STUB_PREEMPT="1")
    assert p.returncode == 0, p.stderr
    names = [c[0] for c in calls]
    assert ["nav-learner", "TERM"] in calls, "the learner was not told to save and stop"
    assert ["scontrol", "requeue", "42"] in calls
    assert not any("--exit-when-idle" in c for c in calls), "a requeued job must not drain the evaluator"
    assert names.index("nav-learner") < len(names) - 1
    # The requeued job (same id) runs the same script again: same run folder, resume auto.
    p2, calls2, _ = run_batch(tmp_path, SLURM_RESTART_COUNT="1")
    lr = first(calls2, "nav-learner")
    assert flag(lr, "--service.out") == str(submit / "runs" / "ppo-42") and flag(lr, "--service.resume") == "auto"


def test_actor_task_runs_one_cpu_worker_per_core(tmp_path):
    p, calls, _ = run_batch(tmp_path, "actors.sbatch", SLURM_CPUS_PER_TASK="32",
                            NAVFLEET_CONNECT="tcp/host:7447")
    assert p.returncode == 0, p.stderr
    a = first(calls, "nav-actor")
    assert flag(a, "--workers") == "32" and flag(a, "--id-prefix") == "a3w" and flag(a, "--device") == "cpu"
    p, calls, _ = run_batch(tmp_path, "actors.sbatch")  # no router address: refuses at once, says why
    assert p.returncode != 0 and "NAVFLEET_CONNECT" in p.stderr and not calls


# ---- what --service.resume auto does with the run folder (the requeue's other half) ----------------------------
def test_resume_auto_resumes_only_when_a_checkpoint_file_exists(tmp_path):
    from nav_learner.service_config import parse_args

    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)  # an empty folder (a pod killed before its first save)
    assert parse_args(["--service.out", str(out), "--service.resume", "auto"])[1].resume is False
    assert parse_args(["--service.out", str(out), "--service.resume=auto"])[1].resume is False
    (out / "checkpoints" / "ckpt-000050.pt").write_bytes(b"x")
    assert parse_args(["--service.out", str(out), "--service.resume", "auto"])[1].resume is True


def test_fresh_start_over_checkpoints_is_refused_unless_asked(tmp_path):
    from nav_learner.service_config import parse_args

    out = tmp_path / "run"
    (out / "checkpoints").mkdir(parents=True)
    (out / "checkpoints" / "ckpt-000050.pt").write_bytes(b"x")
    with pytest.raises(ValueError, match="--service.resume.*--no-service.resume"):
        parse_args(["--service.out", str(out)])
    assert parse_args(["--service.out", str(out), "--no-service.resume"])[1].resume is False
    with pytest.raises(ValueError, match=r"^--service.resume: no checkpoint"):
        parse_args(["--service.out", str(tmp_path / "fresh"), "--service.resume"])


def test_keep_checkpoints_keeps_the_newest_and_every_unevaluated_one(tmp_path):
    import json

    from nav_learner.resume import prune_checkpoints

    ck = tmp_path / "checkpoints"
    ck.mkdir()
    for s in (0, 10, 20, 30, 40):
        (ck / f"ckpt-{s:06d}.pt").write_bytes(b"x")
    (tmp_path / "eval").mkdir()
    (tmp_path / "eval" / "state-abc.json").write_text(json.dumps({"last": 20, "done": {"0": "ok", "20": "ok"}}))
    gone = prune_checkpoints(tmp_path, keep=2)
    assert sorted(p.name for p in gone) == ["ckpt-000000.pt", "ckpt-000020.pt"]  # 10 not evaluated yet: kept
    assert sorted(p.name for p in ck.iterdir()) == ["ckpt-000010.pt", "ckpt-000030.pt", "ckpt-000040.pt"]
    assert prune_checkpoints(tmp_path, keep=0) == []

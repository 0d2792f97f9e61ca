"""One config per run (issue 22): nav-learner --config FILE holds the whole run (TrainConfig keys and a
`service` table, or a run's saved config.json), flags override it."""
import json

import pytest

from nav_common.config import to_dict
from nav_learner.service_config import parse_args


def test_learner_reads_a_non_empty_config_file_and_flags_override_it(tmp_path):
    f = tmp_path / "run.json"
    f.write_text(json.dumps({"seed": 3, "num_envs": 4, "ppo": {"lr": 1e-3},
                             "service": {"policy_lag": 0, "checkpoint_every": 7}}))
    cfg, svc = parse_args(["--config", str(f), "--seed", "5", "--service.out", str(tmp_path / "run")])
    assert (cfg.seed, cfg.num_envs, cfg.ppo.lr) == (5, 4, 1e-3)  # the flag wins; the file's other keys hold
    assert (svc.policy_lag, svc.checkpoint_every, svc.out) == (0, 7, str(tmp_path / "run"))


def test_learner_reads_a_toml_file_with_a_service_table(tmp_path):
    f = tmp_path / "run.toml"
    f.write_text('seed = 2\n[ppo]\nlr = 5e-4\n[service]\npolicy_lag = 0\nrun = "from-file"\n')
    cfg, svc = parse_args(["--config", str(f), "--service.out", str(tmp_path / "run")])
    assert (cfg.seed, cfg.ppo.lr, svc.policy_lag, svc.run) == (2, 5e-4, 0, "from-file")


def test_a_saved_config_json_reads_back_to_the_same_configs(tmp_path):
    cfg, svc = parse_args(["--seed", "9", "--ppo.lr", "2e-4", "--service.policy_lag", "0",
                           "--service.out", str(tmp_path / "run")])
    saved = tmp_path / "config.json"  # the learner's run-folder shape
    saved.write_text(json.dumps({"train": to_dict(cfg), "service": to_dict(svc)}))
    cfg2, svc2 = parse_args(["--config", str(saved)])
    assert (to_dict(cfg2), to_dict(svc2)) == (to_dict(cfg), to_dict(svc))


def test_file_beats_the_environment_and_a_flag_beats_both(tmp_path, monkeypatch):
    monkeypatch.setenv("NAVFLEET_RUN", "from-env")
    out = ["--service.out", str(tmp_path / "run")]
    assert parse_args(out)[1].run == "from-env"
    f = tmp_path / "run.json"
    f.write_text(json.dumps({"service": {"run": "from-file"}}))
    assert parse_args(["--config", str(f), *out])[1].run == "from-file"
    assert parse_args(["--config", str(f), "--service.run", "flag", *out])[1].run == "flag"


@pytest.mark.parametrize("body, words", [
    ({"service": {"no_such": 1}}, "service.'no_such'"),
    ({"ppo": {"lr": "fast"}}, "ppo.lr"),
    ({"service": {"policy_lag": 3}}, "policy_lag"),
])
def test_bad_file_values_are_one_line_errors_naming_the_key(tmp_path, body, words):
    f = tmp_path / "run.json"
    f.write_text(json.dumps(body))
    with pytest.raises(ValueError) as e:
        parse_args(["--config", str(f), "--service.out", str(tmp_path / "run")])
    assert words in str(e.value) and "\n" not in str(e.value)


# ---- policy.depth follows the camera ------------------------------------------------------------------------------
def test_policy_input_follows_the_camera_from_flags_and_from_the_file(tmp_path):
    out = ["--service.out", str(tmp_path / "run")]
    cfg, _ = parse_args(["--env.camera.width", "48", "--env.camera.height", "32", "--env.camera.rgb", *out])
    assert (cfg.policy.depth, cfg.policy.rgb) == ((32, 48), True)
    f = tmp_path / "run.json"
    f.write_text(json.dumps({"env": {"camera": {"width": 40, "height": 40}}}))
    assert parse_args(["--config", str(f), *out])[0].policy.depth == (40, 40)
    assert parse_args(["--config", str(f), "--env.camera.width", "24", *out])[0].policy.depth == (40, 24)
    # an explicit value that agrees is still accepted (old launch lines keep working)
    assert parse_args(["--config", str(f), "--policy.depth", "40", "40", *out])[0].policy.depth == (40, 40)


def test_local_trainer_config_follows_the_camera_too():
    from nav_common.config import config_from_args
    from nav_learner.train_config import TrainConfig

    cfg = config_from_args(TrainConfig, {"env.camera.width": "36", "env.camera.height": "36"}).check()
    assert cfg.policy.depth == (36, 36)


def test_an_explicit_mismatch_is_one_line_naming_both_settings(tmp_path):
    with pytest.raises(ValueError) as e:
        parse_args(["--env.camera.width", "32", "--env.camera.height", "32", "--policy.depth", "64", "64",
                    "--service.out", str(tmp_path / "run")])
    msg = str(e.value)
    assert "--policy.depth 64 64" in msg and "--env.camera.width 32" in msg and "\n" not in msg


# ---- nav-train hands its learner child one file -----------------------------------------------------------------
def test_the_learner_child_resolves_exactly_what_nav_train_resolved(tmp_path, monkeypatch):
    import dataclasses

    from nav_learner.benchmark import DEFAULT
    from nav_learner.nav_train import learner_argv, parser as train_parser
    from nav_learner.service_config import child_argv, save_config

    monkeypatch.setenv("NAVFLEET_RUN", "not-this-one")  # the children inherit nav-train's environment
    out = tmp_path / "run"
    a, extra = train_parser().parse_known_args(["--out", str(out), "--num-envs", "3", "--seed", "4",
                                                "--checkpoint-every", "6", "--ppo.lr", "5e-4",
                                                "--service.policy-lag", "0", "--env.camera.width", "48"])
    bench = dataclasses.replace(DEFAULT, train=a.pairs)
    cfg, svc = parse_args(learner_argv(a, extra, bench, tmp_path / "data", "train-x", "tcp/127.0.0.1:1"))
    out.mkdir()
    path = save_config(out / "run_config.json", cfg, svc)
    argv = child_argv(path, svc)
    assert argv[:2] == ["--config", str(path)] and len(argv) == 3  # nothing re-stated as flags
    cfg2, svc2 = parse_args(argv)
    assert (to_dict(cfg2), to_dict(svc2)) == (to_dict(cfg), to_dict(svc))
    assert (cfg2.num_envs, cfg2.seed, cfg2.ppo.lr, cfg2.policy.depth) == (3, 4, 5e-4, (32, 48))
    assert (svc2.run, svc2.checkpoint_every, svc2.policy_lag) == ("train-x", 6, 0)


# ---- ... and its actor and evaluator children the same file (their own flags beside it) --------------------------
def _old_children_argv(a, data, run, endpoint, extra):
    """nav-train's actor and nav-eval command lines before they read the run's file (every setting a flag)."""
    wandb = []
    for i, f in enumerate(extra):
        name, eq, value = f.partition("=")
        if name in ("--wandb", "--wandb_mode") and (eq or i + 1 < len(extra)):
            wandb += [name, value if eq else extra[i + 1]]
    splits = [x for v in (a.eval_split or ["unseen_pairs"]) for x in v.split(",") if x]
    actors = ["--workers", str(a.workers), "--run", run, "--connect", endpoint, "--connect-timeout", "120",
              "--nice", str(a.actor_nice)]  # (added after the file: an actor's own setting, a flag either way)
    evaluator = ["--dataset", str(data), *(f for x in splits for f in ("--split", x)), "--watch", str(a.out),
                 "--connect", endpoint, "--run", run, "--workers", str(a.eval_workers), "--no-progress",
                 "--seed", str(a.seed), *wandb]
    return actors, evaluator


def _resolved(parser, from_config, argv):
    from nav_common.cli.flags import typed

    p = parser()
    ns = p.parse_args(argv)
    if ns.config:
        from_config(ns, typed(p, argv))
    return {k: v for k, v in vars(ns).items() if k != "config"}


@pytest.mark.parametrize("flags", [
    [],
    ["--workers", "3", "--eval-workers", "2", "--seed", "7", "--eval-split", "seen_pairs,unseen_pairs"],
    ["--wandb", "proj", "--wandb_mode", "offline", "--env.camera.width", "48", "--num-envs", "4"],
])
def test_actor_and_evaluator_children_resolve_the_settings_they_got_as_flags(tmp_path, monkeypatch, flags):
    import dataclasses

    from nav_actors.main import from_config as actor_from_config, parser as actor_parser
    from nav_common.evaluation.cli import from_config as eval_from_config, parser as eval_parser
    from nav_learner.benchmark import DEFAULT
    from nav_learner.nav_train import actor_argv, eval_argv, learner_argv, parser as train_parser
    from nav_learner.service_config import save_config

    monkeypatch.setenv("NAVFLEET_RUN", "not-this-one")  # the children inherit nav-train's environment
    monkeypatch.setenv("NAVFLEET_CONNECT", "tcp/10.9.9.9:1")
    out, data = tmp_path / "run", tmp_path / "data"
    a, extra = train_parser().parse_known_args(["--out", str(out), *flags])
    run, endpoint = "train-x", "tcp/127.0.0.1:1"
    cfg, svc = parse_args(learner_argv(a, extra, dataclasses.replace(DEFAULT, train=a.pairs), data, run, endpoint))
    out.mkdir()
    path = save_config(out / "run_config.json", cfg, svc)
    old_actors, old_eval = _old_children_argv(a, data, run, endpoint, extra)
    new_actors, new_eval = actor_argv(a, path)[2:], eval_argv(a, path)[2:]  # after "-m module"
    assert "--run" not in new_actors + new_eval and "--connect" not in new_actors + new_eval
    assert _resolved(actor_parser, actor_from_config, new_actors) == _resolved(actor_parser, actor_from_config,
                                                                               old_actors)
    assert _resolved(eval_parser, eval_from_config, new_eval) == _resolved(eval_parser, eval_from_config, old_eval)


def test_flags_beside_the_file_win_and_the_file_beats_the_environment(tmp_path, monkeypatch):
    from nav_actors.main import from_config as actor_from_config, parser as actor_parser
    from nav_common.evaluation.cli import from_config as eval_from_config, parser as eval_parser

    monkeypatch.setenv("NAVFLEET_RUN", "from-env")
    f = tmp_path / "run.json"
    f.write_text(json.dumps({"seed": 3, "service": {"run": "from-file", "endpoint": "tcp/127.0.0.1:9",
                                                    "out": "runs/f", "eval_data": "data/f"}}))
    got = _resolved(actor_parser, actor_from_config, ["--config", str(f)])
    assert (got["run"], got["connect"]) == ("from-file", "tcp/127.0.0.1:9")
    got = _resolved(actor_parser, actor_from_config, ["--config", str(f), "--run", "flag", "--connect=tcp/h:1"])
    assert (got["run"], got["connect"]) == ("flag", "tcp/h:1")
    f2 = tmp_path / "joined.json"  # a learner that joined a router: its actors connect there
    f2.write_text(json.dumps({"service": {"connect": "tcp/10.0.0.2:7447"}}))
    got = _resolved(actor_parser, actor_from_config, ["--config", str(f2)])
    assert (got["run"], got["connect"]) == ("from-env", "tcp/10.0.0.2:7447")  # the file has no run: env holds
    got = _resolved(eval_parser, eval_from_config, ["--config", str(f), "--split", "all"])
    assert (got["dataset"], got["watch"], got["run"], got["seed"]) == ("data/f", "runs/f", "from-file", 3)
    got = _resolved(eval_parser, eval_from_config, ["--config", str(f), "--split", "all", "--checkpoint", "c.pt",
                                                    "--seed", "5", "--dataset", "D"])
    assert (got["dataset"], got["watch"], got["run"], got["connect"], got["seed"]) == ("D", None, None, None, 5)


BAD_FILES = {"missing": (None, "cannot read config file"), "bad JSON": ('{"seed": ', "invalid JSON"),
             "unknown key": ('{"service": {"no_such": 1}}', "unknown config key service.'no_such'"),
             "bad value": ('{"seed": "three"}', "seed: expected an integer")}


@pytest.mark.parametrize("case", list(BAD_FILES))
@pytest.mark.parametrize("command", ["nav-actor", "nav-eval"])
def test_a_bad_config_file_is_one_line_and_exit_2(tmp_path, capsys, command, case):
    from nav_actors.main import main as actor_main
    from nav_common.evaluation.cli import main as eval_main

    body, words = BAD_FILES[case]
    f = tmp_path / "run.json"
    if body is not None:
        f.write_text(body)
    main, argv = {"nav-actor": (actor_main, []), "nav-eval": (eval_main, ["--split", "all"])}[command]
    assert main(["--config", str(f), *argv]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{command}: error: ") and words in lines[0], lines


def test_nav_eval_without_a_dataset_or_a_target_says_which_flag(capsys):
    from nav_common.evaluation.cli import main as eval_main

    assert eval_main(["--split", "all", "--expert"]) == 2
    assert eval_main(["--split", "all", "--dataset", "D"]) == 2
    first, second = capsys.readouterr().err.strip().splitlines()
    assert first.startswith("nav-eval: error: the following arguments are required: --dataset")
    assert second.startswith("nav-eval: error: one of the arguments --checkpoint --watch --expert is required")

"""One flag vocabulary (issue 22): every command reads `--a-b` and `--a_b` as the same flag, the same setting
has the same name across commands, and the old spellings stay accepted (hidden from --help)."""
import pytest

from nav_actors.main import parser as actor_parser
from nav_common.cli.dataset import parser as dataset_parser
from nav_common.cli.demo import parser as demo_parser
from nav_common.cli.flags import Parser, add_alias, canonical_argv
from nav_common.cli.router import parser as router_parser
from nav_common.evaluation.cli import parser as eval_parser
from nav_learner.nav_train import parser as train_parser
from nav_learner.service_config import parser as learner_parser
from nav_learner.study.cli import parser as study_parser

EVAL_BASE = ["--dataset", "D", "--split", "all", "--expert"]

# command: (parser, base argv, [(spellings of one setting, value token, namespace dest, parsed value)])
CASES = {
    "nav-train": (train_parser, [], [
        (["--num-envs", "--num_envs", "--envs"], "3", "envs", 3),
        (["--checkpoint-every", "--checkpoint_every", "--eval-every", "--eval_every"], "5", "eval_every", 5),
        (["--eval-pairs", "--eval_pairs"], "7", "eval_pairs", 7),
        # the learner's name for the learner's in-process evaluation (not --eval-every: --checkpoint-every's alias)
        (["--service.eval_every", "--service.eval-every", "--learner-eval-every", "--learner_eval_every"], "6",
         "learner_eval_every", 6),
        (["--seed"], "4", "seed", 4)]),
    "nav-learner": (learner_parser, [], [
        (["--num_envs", "--num-envs"], "3", "num_envs", 3),
        (["--service.checkpoint_every", "--service.checkpoint-every", "--checkpoint-every"], "5",
         "service.checkpoint_every", 5),
        (["--env.camera.max_depth", "--env.camera.max-depth"], "5", "env.camera.max_depth", 5.0),
        (["--service.run", "--run"], "r1", "service.run", "r1"),
        (["--service.zenoh_config", "--zenoh-config", "--zenoh_config"], "z.json5", "service.zenoh_config", "z.json5"),
        (["--service.ranks", "--ranks"], "2", "service.ranks", 2)]),
    "nav-actor": (actor_parser, [], [
        (["--zenoh-config", "--zenoh_config"], "z.json5", "zenoh_config", "z.json5"),
        (["--connect-timeout", "--connect_timeout"], "9", "connect_timeout", 9.0)]),
    "nav-eval": (eval_parser, EVAL_BASE, [
        (["--num-envs", "--num_envs"], "3", "num_envs", 3),
        (["--scene-dir", "--scene_dir"], "S", "scene_dir", "S"),
        (["--env.camera.max_depth", "--env.camera.max-depth"], "5", "env.camera.max_depth", 5.0),
        (["--seed"], "4", "seed", 4)]),
    "nav-dataset show": (dataset_parser, ["show", "D", "--out", "O"], [
        (["--camera", "--resolution"], "32", "resolution", 32),
        (["--scene-dir", "--scene_dir"], "S", "scene_dir", "S")]),
    "nav-demo": (demo_parser, [], [
        (["--camera", "--res"], "32", "res", 32),
        (["--export-glb", "--export_glb"], "x.glb", "export_glb", "x.glb")]),
    "nav-study": (study_parser, [], [
        (["--envs", "--num-envs", "--num_envs"], "3", "envs", 3),
        (["--learner_threads", "--learner-threads"], "2", "learner_threads", 2)]),
    "nav-router": (router_parser, [], [
        (["--retry-s", "--retry_s"], "2", "retry_s", 2.0)]),
}


@pytest.mark.parametrize("command", list(CASES))
def test_every_spelling_of_a_flag_parses_to_the_same_value(command):
    make, base, cases = CASES[command]
    for spellings, token, dest, value in cases:
        for flag in spellings:
            for argv in ([*base, flag, token], [*base, f"{flag}={token}"]):
                ns, _ = make().parse_known_args(argv)
                assert vars(ns).get(dest) == value, (command, argv)


def test_bool_flags_take_both_spellings_of_their_no_form():
    for flag in ("--no-progress", "--no_progress"):
        assert vars(learner_parser().parse_args([flag]))["progress"] is False
    for flag in ("--no-service.resume", "--no_service.resume"):
        assert vars(learner_parser().parse_args([flag]))["service.resume"] is False
    assert train_parser().parse_args(["--no_dashboard"]).no_dashboard is True


def test_old_spellings_are_not_shown_in_help():
    text = train_parser().format_help()
    assert "--checkpoint-every" in text and "--eval-every" not in text and "--envs" not in text
    assert "--service.eval_every" in text and "--learner-eval-every" not in text
    assert "--res " not in demo_parser().format_help()
    assert "--ranks" not in learner_parser().format_help().replace("--service.ranks", "")


def test_unknown_flags_and_values_after_a_double_dash_are_left_alone():
    p = Parser(prog="x")
    p.add_argument("--num-envs")
    add_alias(p, "--envs", "--num-envs")
    assert canonical_argv(p, ["--num_envs=2", "--other_flag", "--", "--envs"]) == [
        "--num-envs=2", "--other_flag", "--", "--envs"]

"""`nav-dataset build --jobs 2` (scenes built in spawned worker processes) writes the same bytes as `--jobs 1`."""
from nav_common.cli.dataset import main

# One training and one validation scene: two jobs, one per worker process (spawned: they import everything anew).
TINY = ["--preset", "small", "--num-train-scenes", "1", "--num-val-scenes", "1", "--train", "3", "--seen", "1",
        "--unseen", "2", "--aug", "2", "--unseen-scenes", "3"]


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_parallel_build_gives_the_same_bytes_as_serial(tmp_path):
    serial, parallel = tmp_path / "jobs1", tmp_path / "jobs2"
    assert main(["build", "--out", str(serial), *TINY, "--jobs", "1"]) == 0
    assert main(["build", "--out", str(parallel), *TINY, "--jobs", "2"]) == 0
    a, b = _files(serial), _files(parallel)
    assert "dataset.json" in a and sum(k.endswith(".json.gz") for k in a) >= 5  # every split was written
    assert sorted(a) == sorted(b)
    for name in a:
        assert a[name] == b[name], name

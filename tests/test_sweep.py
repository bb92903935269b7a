"""``modeswitch sweep`` on the tiny profile (a 2x1 grid, 2 seeds, serial): one row per point
and seed, the mean and spread per point, the figure; a rerun finds every stage cached. And the
backend switch without Ray: the serial path needs no Ray, and asking for Ray without it, or
for a cluster without Ray, is a one-line error."""

import csv
import json
import sys

import numpy as np
import pytest

from modeswitch import parallel
from modeswitch.cli import main
from modeswitch.cli import sweep as sweep_cli
from modeswitch.errors import ModeswitchError
from modeswitch.experiments import sweep as sw
from modeswitch.experiments.tasks import makespan, projected_stage

GRID = {"rho": (0.6, 1.0), "loss": (0.05,)}


@pytest.fixture(scope="module")
def tiny_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    return out, sw.sweep("tiny", GRID, 2, out, progress=False)


def test_sweep_writes_a_row_per_point_and_seed(tiny_sweep):
    out, table = tiny_sweep
    rows = table["rows"]
    assert [(r["rho"], r["loss"], r["seed"]) for r in rows] == [
        (0.6, 0.05, 0),
        (0.6, 0.05, 1),
        (1.0, 0.05, 0),
        (1.0, 0.05, 1),
    ]
    for row in rows:
        results = json.loads((out / row["results"]).read_text())
        systems = results["sessions"]["summary"]["systems"]
        assert row["proposed_success_rate"] == systems["proposed"]["success_rate"]
        assert row["conventional_comm_load"] == systems["conventional"]["comm_load"]
        assert results["config"]["profile"]["sessions"]["rho"] == row["rho"]
        assert results["config"]["profile"]["seed"] == row["seed"]
    # a seed's points share its upstream stages; the seeds do not
    keys = [json.loads((out / r["results"]).read_text())["stage_keys"] for r in rows]
    assert keys[0]["agent"] == keys[2]["agent"] and keys[0]["sessions"] != keys[2]["sessions"]
    assert keys[0]["dataset"] != keys[1]["dataset"]


def test_sweep_aggregates_mean_and_spread_over_seeds(tiny_sweep):
    out, table = tiny_sweep
    assert json.loads((out / "sweep.json").read_text())["aggregate"] == table["aggregate"]
    assert [(a["rho"], a["seeds"]) for a in table["aggregate"]] == [(0.6, 2), (1.0, 2)]
    for entry in table["aggregate"]:
        mine = [r for r in table["rows"] if r["rho"] == entry["rho"]]
        values = [r["proposed_comm_load"] for r in mine]
        assert entry["proposed_comm_load_mean"] == pytest.approx(np.mean(values))
        assert entry["proposed_comm_load_std"] == pytest.approx(np.std(values, ddof=1))
    with open(out / "sweep.csv", newline="") as handle:
        lines = list(csv.DictReader(handle))
    assert [line["seed"] for line in lines] == ["0", "1", "0", "1", "mean", "std", "mean", "std"]
    assert float(lines[4]["conventional_success_rate"]) == pytest.approx(
        table["aggregate"][0]["conventional_success_rate_mean"]
    )
    assert (out / "sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_sweep_rerun_finds_every_stage_cached(tiny_sweep):
    out, table = tiny_sweep
    again = sw.sweep("tiny", {"rho": (1.0,), "loss": (0.05,)}, 1, out, progress=False)
    tasks = json.loads(
        (out / again["rows"][0]["results"]).parent.joinpath("tasks.json").read_text()
    )
    assert all(stage["cached"] for stage in tasks["summary"].values())
    assert again["rows"][0]["proposed_success_rate"] == table["rows"][2]["proposed_success_rate"]


def test_grid_keys_agree_between_the_command_line_and_the_sweep():
    assert set(sweep_cli.GRID_KEYS) == set(sw.GRID_KEYS)


def test_apply_point_sets_the_stage_configurations():
    from modeswitch.experiments.reproduce import resolve_profile

    profile = sw.apply_point(resolve_profile("tiny", 3), {"rho": 0.6, "loss": 0.3, "psi": 0.9})
    assert (profile.sessions.rho, profile.sessions.loss, profile.seed) == (0.6, 0.3, 3)
    assert profile.agent.env["psi"] == 0.9
    with pytest.raises(ModeswitchError, match="grid key 'beta' is unknown"):
        sw.points({"beta": (1.0,)})


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--grid", "beta=1"], "unknown key 'beta'"),
        (["--grid", "rho"], "expected KEY=V1,V2,..."),
        (["--grid", "rho=0.5,2"], "must be a probability in [0, 1], got '2'"),
        (["--grid", "rho=0.5,0.5"], "rho lists a value twice"),
        (["--grid", "rho=0.5", "--seeds", "0"], "must be an integer in [1, 1000]"),
    ],
)
def test_bad_sweep_arguments_are_one_line_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["sweep", "--profile", "tiny", *argv])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_grid_key_given_twice_is_a_one_line_error(tmp_path, capsys):
    argv = ["sweep", "--profile", "tiny", "--grid", "rho=0.5", "--grid", "rho=0.6"]
    assert main([*argv, "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (
        "modeswitch: error: --grid rho is given twice; list all its values in one\n"
    )


def test_an_address_without_ray_is_a_one_line_error(tmp_path, capsys):
    argv = ["reproduce", "--profile", "tiny", "--out", str(tmp_path), "--address", "x:1"]
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        "modeswitch: error: --address names a Ray cluster; it needs --backend ray\n"
    )
    assert not (tmp_path / "stages").exists()


def test_ray_backend_without_the_extra_says_how_to_install_it(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails, as without the extra
    argv = ["reproduce", "--profile", "tiny", "--out", str(tmp_path), "--backend", "ray"]
    assert main(argv) == 2
    assert capsys.readouterr().err == (
        "modeswitch: error: --backend ray needs the extra 'ray': pip install -e '.[ray]'\n"
    )
    with pytest.raises(ModeswitchError, match="needs the extra 'ray'"), parallel.backend("ray"):
        pass


def test_an_unknown_backend_is_a_clear_error():
    with (
        pytest.raises(ModeswitchError, match="backend 'dask' is unknown"),
        parallel.backend("dask"),
    ):
        pass


def double(number: int) -> int:
    return 2 * number


def test_the_serial_backend_records_every_job():
    assert parallel.current_backend() == "serial" and not parallel.out_of_process(1)
    with parallel.recording() as batches:
        assert parallel.map_jobs(double, [1, 2, 3], 1, "doubling", progress=False) == [2, 4, 6]
    (batch,) = batches
    assert (batch.desc, batch.backend, [t.index for t in batch.tasks]) == (
        "doubling",
        "serial",
        [0, 1, 2],
    )
    assert all(t.attempts == 1 and t.seconds >= 0 for t in batch.tasks)


def test_the_projection_schedules_the_longest_jobs_first():
    assert makespan([4.0, 3.0, 3.0, 2.0], 2) == 6.0
    assert makespan([4.0, 3.0, 3.0, 2.0], None) == 4.0 == makespan([4.0, 1.0], 8)
    assert makespan([], 2) == 0.0
    entry = {
        "seconds": 12.0,
        "cached": False,
        "batches": [{"seconds": 10.0, "tasks": [{"seconds": s} for s in (4.0, 3.0, 3.0)]}],
    }
    assert projected_stage(entry, 1) == 12.0  # 2 s outside the jobs, 10 s of jobs
    assert projected_stage(entry, 2) == 2.0 + 6.0
    assert projected_stage(entry, None) == 2.0 + 4.0

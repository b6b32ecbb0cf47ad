"""Sweeps on a real ``distributed.LocalCluster`` of worker processes: results equal to
``gridkit run`` one variant at a time, resume after a killed worker and an interrupt, failures
recorded, bad sweep files refused with one line and nothing written."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")
pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

from gridkit.cli import main  # noqa: E402
from gridkit.errors import SweepError  # noqa: E402
from gridkit.exploration import (  # noqa: E402
    load_sweep,
    pareto,
    read_table,
    sweep,
    sweep_from_dict,
    variant_dir,
)

OUTPUTS = ("grid.json", "grid_unrelaxed.json", "metrics.json", "nodes.csv", "members.csv")

CASE = """\
name = "sweep test"
[surface]
builtin = "relaxation_example"
[[guides]]
polyline = [[-18.0, -13.0], [18.0, 13.0]]
[[guides]]
polyline = [[-18.0, 13.0], [18.0, -13.0]]
[grid]
rod_length = 5.0
[relax]
enabled = true
iterations = 40
[output]
formats = ["json", "csv", "html"]
"""


@pytest.fixture(scope="module")
def client():
    """A LocalCluster of two worker processes, one thread each (closed after the module)."""
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None)
    with distributed.Client(cluster) as c:
        yield c
    cluster.close()


@pytest.fixture
def case_file(tmp_path: Path) -> Path:
    path = tmp_path / "case.toml"
    path.write_text(CASE)
    return path


def write_sweep(tmp_path: Path, text: str, name: str = "sweep.toml") -> Path:
    path = tmp_path / name
    path.write_text('case = "case.toml"\n' + text)
    return path


def worker_pids(client) -> set[int]:
    return set(client.run(os.getpid).values())


# --------------------------------------------------------------------------- equal to gridkit run
def test_variants_equal_gridkit_run_one_by_one(tmp_path, case_file, client):
    path = write_sweep(tmp_path, """
[axes.grid]
rod_length = [4.0, 6.0]
pattern = ["quad", "triangle"]
[axes.design]
rotate_1 = [0.0, 8.0]
[axes.relax]
method = ["fair", "particle_spring"]
""")
    spec = load_sweep(path)
    assert len(spec.variants) == 16
    out = tmp_path / "out"
    table = sweep(spec, out, client=client)
    assert table["status"].tolist() == ["ok"] * 16
    assert table["id"].tolist() == [v.id for v in spec.variants]
    # the work was spread over both worker processes
    assert len(set(table["worker"])) == 2
    for variant in spec.variants[::3]:
        case_toml = variant_dir(out, variant.id) / "case.toml"
        alone = tmp_path / "alone" / variant.id
        assert main(["run", str(case_toml), "--out", str(alone), "--quiet"]) == 0
        for name in OUTPUTS:
            assert (alone / name).read_bytes() == \
                (variant_dir(out, variant.id) / name).read_bytes(), (variant.id, name)
        metrics = json.loads((alone / "metrics.json").read_text())
        row = table.set_index("id").loc[variant.id]
        assert row["delta"] == metrics["after"]["delta"]
        assert row["unrelaxed.delta"] == metrics["before"]["delta"]
        assert row["nodes"] == metrics["counts"]["nodes"]
        assert row["relaxation.method"] == variant.params["relax.method"]
        assert row["grid.rod_length"] == variant.params["grid.rod_length"]
    # the table on disk is the one returned
    on_disk = read_table(out)
    pd.testing.assert_frame_equal(on_disk.drop(columns=["time.total"]),
                                  table.drop(columns=["time.total"]), check_dtype=False)


def test_rerun_skips_every_variant(tmp_path, case_file, client):
    path = write_sweep(tmp_path, "[axes.grid]\nrod_length = [4.0, 6.0]\n")
    out = tmp_path / "out"
    # through the scheduler's address, as --scheduler does (an existing cluster)
    address = client.scheduler.address
    first = sweep(path, out, scheduler=address, workers=2)
    assert first.attrs["workers"] == 2
    stamps = {p: p.stat().st_mtime_ns for p in (out / "variants").glob("*/row.json")}
    again = sweep(path, out, scheduler=address)
    assert first.attrs["computed"] == 2 and again.attrs["computed"] == 0
    assert again.attrs["reused"] == 2
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps
    cols = ["id", "status", "delta", "nodes"]
    pd.testing.assert_frame_equal(first[cols], again[cols])


# --------------------------------------------------------------------------- resume
def test_killed_worker_and_interrupt_lose_no_row_and_recompute_none(tmp_path, case_file,
                                                                    client):
    path = write_sweep(tmp_path, """
[axes.grid]
rod_length = [4.0, 4.5, 5.0, 5.5, 6.0]
[axes.relax]
fairness_weight = [2.0, 5.0]
""")
    spec = load_sweep(path)
    total = len(spec.variants)
    assert total == 10
    out = tmp_path / "out"
    killed: list[int] = []
    before = worker_pids(client)

    def chaos(status):
        if status.computed == 1 and not killed:
            pid = next(iter(before))
            killed.append(pid)
            os.kill(pid, signal.SIGKILL)     # a worker dies mid-sweep
        if status.computed == 5:
            raise KeyboardInterrupt          # then Ctrl-C

    with pytest.raises(KeyboardInterrupt):
        sweep(spec, out, client=client, progress=chaos, table_every=0.0)
    assert killed
    finished = {p.parent.name: (p.stat().st_ino, p.stat().st_mtime_ns)
                for p in (out / "variants").glob("*/row.json")}
    # every finished variant is whole and in the table written at the interrupt
    assert len(finished) == 5
    for vid in finished:
        assert sorted(p.name for p in variant_dir(out, vid).iterdir()) == sorted(
            [*OUTPUTS, "case.toml", "row.json"])
    assert set(read_table(out)["id"]) == set(finished)
    assert not [p for p in (out / "variants").iterdir() if p.name.startswith(".")]

    # wait until the nanny has restarted the killed worker
    deadline = time.time() + 60
    while len(client.scheduler_info()["workers"]) < 2 and time.time() < deadline:
        time.sleep(0.2)
    resumed = sweep(spec, out, client=client)
    assert resumed.attrs["reused"] == 5
    assert resumed.attrs["computed"] == total - 5
    assert resumed.attrs["lost"] == 0
    assert resumed["id"].tolist() == [v.id for v in spec.variants]  # every variant, once
    assert resumed["status"].tolist() == ["ok"] * total
    # the rows finished before the interrupt were not written again
    assert {vid: ((variant_dir(out, vid) / "row.json").stat().st_ino,
                  (variant_dir(out, vid) / "row.json").stat().st_mtime_ns)
            for vid in finished} == finished
    # and the resumed rows equal a sweep run in one go
    whole = sweep(spec, tmp_path / "whole", client=client)
    cols = ["id", "delta", "length_classes", "turning_p95_deg", "nodes", "unrelaxed.delta"]
    pd.testing.assert_frame_equal(resumed[cols], whole[cols])


def test_ctrl_c_on_the_command_line_keeps_the_finished_variants(tmp_path, case_file, client):
    """A real SIGINT to ``gridkit sweep`` and its local cluster's processes (a terminal's
    Ctrl-C reaches the whole process group): exit 130, every finished variant kept whole, the
    next run computes only the others."""
    import subprocess
    import sys

    path = write_sweep(tmp_path, """
[axes.grid]
rod_length = [4.0, 4.5, 5.0, 5.5, 6.0]
[axes.relax]
fairness_weight = [1.0, 3.0]
""")
    out = tmp_path / "out"
    command = [sys.executable, "-m", "gridkit.cli", "sweep", str(path), "--out", str(out),
               "--workers", "2"]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if len(list(out.glob("variants/*/row.json"))) >= 3:
                break
            time.sleep(0.05)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 130, err
    assert "sweep interrupted; the finished variants are kept" in err
    finished = {p.parent.name: p.stat().st_mtime_ns for p in out.glob("variants/*/row.json")}
    assert 3 <= len(finished) < 10
    for vid in finished:
        assert sorted(p.name for p in variant_dir(out, vid).iterdir()) == sorted(
            [*OUTPUTS, "case.toml", "row.json"])
    assert set(read_table(out)["id"]) == set(finished)
    resumed = sweep(path, out, client=client)
    assert resumed.attrs["reused"] == len(finished)
    assert resumed.attrs["computed"] == 10 - len(finished)
    assert len(resumed) == 10 and resumed["id"].is_unique
    assert {vid: (variant_dir(out, vid) / "row.json").stat().st_mtime_ns
            for vid in finished} == finished


# --------------------------------------------------------------------------- failures
def test_failing_variant_is_recorded_and_does_not_stop_the_others(tmp_path, case_file,
                                                                  client):
    path = write_sweep(tmp_path, """
[axes.design]
cross_x = [0.0, 400.0, 3.0]       # 400 m pushes both guides off the 40 m roof
""")
    out = tmp_path / "out"
    table = sweep(path, out, client=client)
    assert table["status"].tolist() == ["ok", "failed", "ok"]
    failed = table.iloc[1]
    assert "lies entirely off the surface" in failed["error"]
    assert failed["error"].startswith(str(variant_dir(out, failed["id"]).resolve()))
    assert np.isnan(failed["delta"])
    assert table.attrs["failed"] == 1
    assert sorted(p.name for p in variant_dir(out, failed["id"]).iterdir()) == [
        "case.toml", "row.json"]
    # gridkit run of the failed variant's case file says the same, exit 2
    assert main(["run", str(variant_dir(out, failed["id"]) / "case.toml"), "--out",
                 str(tmp_path / "alone"), "--quiet"]) == 2
    # a failure is a result: not recomputed, unless asked
    assert sweep(path, out, client=client).attrs["computed"] == 0
    retried = sweep(path, out, client=client, retry_failed=True)
    assert retried.attrs["computed"] == 1 and retried["status"].tolist()[1] == "failed"


def test_cli_sweep_on_a_local_cluster_and_resume(tmp_path, case_file, capsys):
    path = write_sweep(tmp_path, "[axes.grid]\nrod_length = [5.0, 6.0]\n")
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out), "--workers", "2"]) == 0
    captured = capsys.readouterr()
    assert "2 computed, 0 reused" in captured.out
    assert "on 2 Dask workers" in captured.err
    assert len(read_table(out)) == 2
    assert main(["sweep", str(path), "--out", str(out)]) == 0
    assert "0 computed, 2 reused" in capsys.readouterr().out


# --------------------------------------------------------------------------- bad sweep files
BAD_SWEEPS = [
    ("[axes.grid]\nrod_length = [4.0]\nbogus = 1\n", "axes.grid.bogus: unknown key"),
    ("mode = \"all\"\n[axes.grid]\nrod_length = [4.0]\n", "mode: must be \"grid\""),
    ("mode = \"random\"\n[axes.grid]\nrod_length = [4.0]\n", "samples: missing"),
    ("mode = \"random\"\nsamples = 3\n[axes.grid]\nrod_length = [4.0, 5.0]\n",
     "samples: = 3 is more than the 2 combinations"),
    ("samples = 3\n[axes.grid]\nrod_length = [4.0]\n", "samples: is for mode = \"random\""),
    ("[axes.grid]\nrod_length = []\n", "axes.grid.rod_length: is an empty list"),
    ("[axes.grid]\nrod_length = [4.0, 4]\n", "axes.grid.rod_length[1]: repeats the value"),
    ("[axes.grid]\nrod_length = {start = 4.0, stop = 6.0, step = 1.0, count = 3}\n",
     "exactly one of step or count"),
    ("[axes.grid]\nrod_length = {start = 6.0, stop = 4.0, step = 1.0}\n", "must be >= start"),
    ("[axes.grid]\nrod_length = [4.0, -1.0]\n",
     "axes.grid.rod_length[1]: must be a positive length in metres, got -1"),
    ("[axes.grid]\npattern = [\"quad\", \"hex\"]\n", "axes.grid.pattern[1]: must be \"quad\""),
    ("[axes.surface]\nbuiltin = [\"stadium\"]\n", "axes.surface: cannot be varied"),
    ("[axes.relax]\nk_spring = [10.0, 20.0]\n",
     "axes.relax.k_spring: is a parameter of method 'particle_spring' and no variant uses it"),
    ("[axes.relax]\nmethod = [\"fair\", \"simplex\"]\n", "axes.relax.method[1]: must be one of"),
    ("[axes.design]\nrotate_3 = [1.0]\n", "axes.design.rotate_3: unknown key"),
    ("[axes]\n", "axes: has no axis"),
    ("extra = 1\n[axes.grid]\nrod_length = [4.0]\n", "extra: unknown key"),
    ("[axes.grid\n", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "expected"), BAD_SWEEPS, ids=[e for _, e in BAD_SWEEPS])
def test_bad_sweep_file_exits_2_with_one_line_and_writes_nothing(tmp_path, case_file, capsys,
                                                                 text, expected):
    path = write_sweep(tmp_path, text)
    out = tmp_path / "out"
    assert main(["sweep", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    assert err.startswith(f"gridkit: error: {path}: ")
    assert expected in err
    assert not out.exists()


def test_bad_base_case_and_missing_case(tmp_path, capsys):
    (tmp_path / "case.toml").write_text(CASE.replace("rod_length = 5.0", "rod_length = -5.0"))
    path = write_sweep(tmp_path, "[axes.grid]\nrod_length = [4.0]\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    assert "case.toml: grid.rod_length: must be a positive length" in capsys.readouterr().err
    missing = tmp_path / "s2.toml"
    missing.write_text('case = "nope.toml"\n[axes.grid]\nrod_length = [4.0]\n')
    assert main(["sweep", str(missing), "--out", str(tmp_path / "out")]) == 2
    assert "s2.toml: case: no such case file" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_second_guide_parameter_on_a_single_guide_case(tmp_path, capsys):
    one = CASE.replace('[[guides]]\npolyline = [[-18.0, 13.0], [18.0, -13.0]]\n', "")
    (tmp_path / "case.toml").write_text(one)
    path = write_sweep(tmp_path, "[axes.design]\nrotate_2 = [0.0, 5.0]\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "axes.design.rotate_2[1]: shapes a second guide and the case has one" in err


def test_bad_workers_on_the_command_line(tmp_path, case_file, capsys):
    path = write_sweep(tmp_path, "[axes.grid]\nrod_length = [4.0]\n")
    assert main(["sweep", str(path), "--out", str(tmp_path / "out"), "--workers", "0"]) == 2
    assert capsys.readouterr().err == "gridkit: error: --workers must be an integer >= 1, got 0\n"
    assert not (tmp_path / "out").exists()


def test_unreachable_scheduler_writes_nothing(tmp_path, case_file, monkeypatch):
    from gridkit.exploration import engine

    monkeypatch.setattr(engine, "CONNECT_TIMEOUT", 2.0)
    path = write_sweep(tmp_path, "[axes.grid]\nrod_length = [4.0]\n")
    with pytest.raises(SweepError, match="cannot connect to the Dask scheduler"):
        sweep(path, tmp_path / "out", scheduler="tcp://127.0.0.1:9")
    with pytest.raises(SweepError, match="not both"):
        sweep(path, tmp_path / "out", scheduler="tcp://127.0.0.1:9", client=object())
    with pytest.raises(SweepError, match="a client given brings its own workers"):
        sweep(path, tmp_path / "out", workers=2, client=object())
    with pytest.raises(SweepError, match="workers must be an integer >= 1"):
        sweep(path, tmp_path / "out", workers=0)
    assert not (tmp_path / "out").exists()


# --------------------------------------------------------------------------- variants
def test_grid_and_random_modes(tmp_path, case_file):
    axes = ("[axes.grid]\nrod_length = {start = 4.0, stop = 6.0, step = 0.5}\n"
            "[axes.design]\nrotate_1 = {start = -10.0, stop = 10.0, count = 5}\n")
    grid = load_sweep(write_sweep(tmp_path, axes))
    assert [a.values for a in grid.axes] == [(4.0, 4.5, 5.0, 5.5, 6.0),
                                             (-10.0, -5.0, 0.0, 5.0, 10.0)]
    assert len(grid.variants) == 25
    # the last axis varies fastest
    assert [v.params["design.rotate_1"] for v in grid.variants[:5]] == [-10.0, -5.0, 0.0, 5.0,
                                                                         10.0]
    random = load_sweep(write_sweep(tmp_path, 'mode = "random"\nsamples = 7\nseed = 3\n' + axes,
                                    "r.toml"))
    again = load_sweep(tmp_path / "r.toml")
    assert [v.id for v in random.variants] == [v.id for v in again.variants]
    assert len({v.id for v in random.variants}) == 7
    assert {v.id for v in random.variants} <= {v.id for v in grid.variants}
    other = load_sweep(write_sweep(tmp_path, 'mode = "random"\nsamples = 7\nseed = 4\n' + axes,
                                   "r2.toml"))
    assert [v.id for v in other.variants] != [v.id for v in random.variants]


def test_variant_ids_hash_resolved_inputs(tmp_path, case_file):
    spec = load_sweep(write_sweep(tmp_path, """
[axes.relax]
method = ["fair", "particle_spring"]
fairness_weight = [5.0, 1.0]
"""))
    # fairness_weight = 5.0 is fair's default: the first variant is the base case itself; the
    # particle spring does not take a fairness weight, so its two combinations are one variant
    assert len(spec.variants) == 3
    from gridkit.exploration import variant_id

    assert spec.variants[0].id == variant_id(spec.base)
    spring = [v for v in spec.variants if v.params["relax.method"] == "particle_spring"]
    assert len(spring) == 1 and spring[0].params["relax.fairness_weight"] is None
    assert spring[0].data["relax"] == {"enabled": True, "iterations": 40,
                                       "method": "particle_spring"}
    # the same inputs from another sweep (another axis order) have the same ID
    other = load_sweep(write_sweep(tmp_path, """
[axes.relax]
fairness_weight = [1.0]
""", "other.toml"))
    assert other.variants[0].id == spec.variants[1].id


ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize(("name", "count"), [("british_museum/case1.sweep.toml", 96),
                                             ("british_museum/case1_random.sweep.toml", 100),
                                             ("stadium/stadium.sweep.toml", 36)])
def test_the_example_sweeps(name, count, capsys):
    spec = load_sweep(ROOT / "case_studies" / name)
    assert len(spec.variants) == count
    assert len({v.id for v in spec.variants}) == count
    assert main(["cases"]) == 0
    listed = capsys.readouterr().out.split("sweep files (gridkit sweep):")
    assert name in listed[1] and name not in listed[0]


def test_sweep_from_dict_names_its_keys():
    with pytest.raises(SweepError, match=r"^<sweep dict>: case: missing"):
        sweep_from_dict({"axes": {"grid": {"rod_length": [4.0]}}})


# --------------------------------------------------------------------------- pareto
def test_pareto_equals_brute_force_and_leaves_out_failures():
    rng = np.random.default_rng(5)
    table = pd.DataFrame({"delta": rng.integers(0, 6, 200).astype(float),
                          "turning": rng.integers(0, 6, 200).astype(float),
                          "classes": rng.integers(0, 6, 200),
                          "status": ["ok"] * 199 + ["failed"]})
    table.loc[3, "delta"] = np.nan
    front = pareto(table, ["delta", "turning", "classes"])
    values = table[["delta", "turning", "classes"]].to_numpy(float)
    expected = []
    for i in range(len(table)):
        if table["status"][i] != "ok" or np.isnan(values[i]).any():
            continue
        beaten = any(np.all(values[j] <= values[i]) and np.any(values[j] < values[i])
                     for j in range(len(table))
                     if table["status"][j] == "ok" and not np.isnan(values[j]).any())
        if not beaten:
            expected.append(i)
    assert front.index.tolist() == expected
    assert 0 < len(front) < len(table)
    maxed = pareto(table, {"delta": "min", "classes": "max"})
    assert maxed["classes"].max() == table[table["status"] == "ok"]["classes"].max()


def test_pareto_bad_objectives():
    table = pd.DataFrame({"delta": [1.0], "id": ["a"]})
    with pytest.raises(SweepError, match="no column 'nodes'"):
        pareto(table, ["nodes"])
    with pytest.raises(SweepError, match="'id' is not a numeric column"):
        pareto(table, ["id"])
    with pytest.raises(SweepError, match="must be \"min\" or \"max\""):
        pareto(table, {"delta": "least"})
    with pytest.raises(SweepError, match="at least one objective"):
        pareto(table, [])

"""torchfield-collect: statuses, statistics that count only what they average, and folders
damaged in every way a sweep folder gets damaged (none may crash it or pass as finished)."""

from __future__ import annotations

import contextlib
import csv
import errno
import json
import os
import shutil
import signal
import socket
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchfield.app import collect as collect_mod
from torchfield.app.config import job_config, register, to_config
from torchfield.app.jobs import (
    LOCK_NAME,
    SWEEP_RECORD,
    JobIdentity,
    config_hash,
    folder_status,
    move_aside,
    new_run_id,
    normalise_overrides,
    record_hashes,
    resume_decision,
)
from torchfield.app.main import config_dir
from torchfield.app.run import config_container, run_job
from torchfield.io import write_json, write_npz

register()
OVERRIDES = [["network.n=16", "noise=gaussian", "plot=False", "seed=0"],  # as the sweeper writes them
             ["network.n=16", "noise=gaussian", "plot=False", "seed=1"]]


def _hydra_job(folder: Path, num: int, overrides: list[str]):
    """One job folder as a sweep leaves it: .hydra/ as Hydra writes it, then the app's job."""
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3", job_name="test"):
        cfg = compose(config_name="config", overrides=overrides)
    hyd = folder / ".hydra"
    hyd.mkdir(parents=True)
    OmegaConf.save(OmegaConf.create(overrides), hyd / "overrides.yaml")
    OmegaConf.save(job_config(cfg), hyd / "config.yaml")
    run_job(to_config(cfg), folder, JobIdentity.create(config_container(cfg), overrides, num))


@pytest.fixture(scope="module")
def _sweep_template(tmp_path_factory):
    root = tmp_path_factory.mktemp("template") / "sweep"
    for num, ovs in enumerate(OVERRIDES):
        _hydra_job(root / str(num), num, ovs)
    (root / "multirun.yaml").write_text(
        "hydra:\n  sweep:\n    subdir: ${hydra.job.num}\n  overrides:\n    task:\n    - network.n=16\n"
        "    - noise=gaussian\n    - plot=false\n    - seed=0,1\n")
    return root


@pytest.fixture
def sweep(_sweep_template, tmp_path):
    dest = tmp_path / "sweep"
    shutil.copytree(_sweep_template, dest)
    return dest


def _metrics(job: Path) -> dict:
    return json.loads((job / "metrics.json").read_text())


def test_a_real_sweep_collects_as_finished(sweep):
    res = collect_mod.collect(sweep, plot=False)
    assert [j.status for j in res["jobs"]] == ["finished", "finished"]
    assert res["expected"] == 2 and res["counts"]["missing"] == 0
    (g,) = res["groups"]
    vals = [_metrics(sweep / n)["rel_error"] for n in ("0", "1")]
    assert (g["jobs"], g["used"], g["unconverged"], g["rel_error_n"], g["rel_error_nonfinite"]) == (2, 2, 0, 2, 0)
    assert g["rel_error_mean"] == pytest.approx(np.mean(vals), rel=1e-12)
    assert collect_mod.main([str(sweep), "--no-plot"]) == 0


def _rewrite(path: Path, **changes):
    write_json(path, {**json.loads(path.read_text()), **changes})


def _rewrite_result(job: Path, **changes):
    """metrics.json with other values, as a job would have written them: hashes recorded again."""
    _rewrite(job / "metrics.json", **changes)
    record_hashes(job, _metrics(job)["files"])


def alter_x_hat(npz: Path, n: int = 8) -> int:
    """Flip ``n`` bytes in the middle of x_hat's data inside ``npz`` (the zip's layout, its
    directory and every other member untouched): ``np.load(npz)['x_hat']`` then fails its CRC
    check. Returns the offset altered."""
    with zipfile.ZipFile(npz) as z:
        info = z.getinfo("x_hat.npy")
        assert info.compress_type == zipfile.ZIP_STORED
    data = bytearray(npz.read_bytes())
    name_len, extra_len = int.from_bytes(data[info.header_offset + 26: info.header_offset + 28], "little"), \
        int.from_bytes(data[info.header_offset + 28: info.header_offset + 30], "little")
    start = info.header_offset + 30 + name_len + extra_len  # the member's bytes: .npy header, data
    at = start + info.file_size - info.file_size // 4  # inside the float64 data, past the header
    data[at: at + n] = bytes(b ^ 0xFF for b in data[at: at + n])
    npz.write_bytes(bytes(data))
    return at


def _x_hat_resaved(job: Path):
    """result.npz rewritten whole by np.savez, a valid zip of the same run with another x_hat."""
    d = dict(np.load(job / "result.npz"))
    d["x_hat"] = d["x_hat"] + 1e-3
    np.savez(job / "result.npz", **d)


def _hashes_never_recorded(job: Path):
    """Stopped between the last metrics.json and run.json's hashes."""
    run = json.loads((job / "run.json").read_text())
    run.pop("sha256")
    write_json(job / "run.json", run)


def _truncate(path: Path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _other_npz(job: Path):
    d = dict(np.load(job / "result.npz"))
    d["run_id"] = np.array(new_run_id())
    write_npz(job / "result.npz", **d)


def _fifo(path: Path):
    path.unlink()
    os.mkfifo(path)


def _link(path: Path, target):
    path.unlink()
    path.symlink_to(target)


def _loop(path: Path):
    path.unlink()
    path.symlink_to(path.name)  # a link to itself: ELOOP


def _folder_a_link(job: Path):
    real = job.parent.parent / "elsewhere"
    job.rename(real)
    job.symlink_to(real)


def _hydra_write_stopped(job: Path):
    """Hydra's write of .hydra/ hit a full disk: config.yaml there, nothing after it, no job."""
    for p in job.iterdir():
        if p.name != ".hydra":
            p.unlink()
    for p in (job / ".hydra").iterdir():
        if p.name != "config.yaml":
            p.unlink()


def _killed(job: Path):
    """Killed mid-run (kill -9): no metrics.json, and the lock file of a process that is gone."""
    (job / "metrics.json").unlink()
    (job / LOCK_NAME).write_text(json.dumps({"pid": 2**22 + 12345, "host": socket.gethostname(),
                                             "started": "then"}))


def _running(job: Path):
    (job / "metrics.json").unlink()
    (job / LOCK_NAME).write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname(),
                                             "started": "now"}))


def _figure_never_drawn(job: Path):
    _rewrite(job / "metrics.json", plot=True, figure=None, plot_error=None)


# (how the folder of job 1 is damaged, the status collect must give it, words of the reason,
#  what a resume does with it)
DAMAGES = {
    "metrics_is_a_list": (lambda j: (j / "metrics.json").write_text("[1, 2]"), "corrupt",
                          "metrics.json holds a JSON list, not an object", "run"),
    "metrics_truncated": (lambda j: _truncate(j / "metrics.json"), "corrupt", "metrics.json is not valid JSON",
                          "run"),
    "metrics_not_text": (lambda j: (j / "metrics.json").write_bytes(b"\xff\xfe\x00garbage"), "corrupt",
                         "metrics.json is not UTF-8 text (not read)", "run"),
    "metrics_is_a_fifo": (lambda j: _fifo(j / "metrics.json"), "corrupt", "is a FIFO, not a regular file", "run"),
    "metrics_links_to_dev_zero": (lambda j: _link(j / "metrics.json", "/dev/zero"), "corrupt",
                                  "is a device or socket, not a regular file", "run"),
    "metrics_a_link_loop": (lambda j: _loop(j / "metrics.json"), "corrupt",
                            "metrics.json cannot be examined: Too many levels of symbolic links", "run"),
    "overrides_is_a_fifo": (lambda j: _fifo(j / ".hydra" / "overrides.yaml"), "finished",
                            ".hydra/overrides.yaml is a FIFO, not a regular file (not read) (the job is identified by multirun.yaml)",
                            "skip"),
    "overrides_not_yaml": (lambda j: (j / ".hydra" / "overrides.yaml").write_text("{a: ["), "finished",
                           ".hydra/overrides.yaml is not valid YAML", "skip"),
    "overrides_a_mapping": (lambda j: (j / ".hydra" / "overrides.yaml").write_text("a: 1\n"), "finished",
                            ".hydra/overrides.yaml is not a list of overrides", "skip"),
    "overrides_deleted": (lambda j: (j / ".hydra" / "overrides.yaml").unlink(), "finished",
                          ".hydra/overrides.yaml is missing", "skip"),
    "hydra_deleted": (lambda j: shutil.rmtree(j / ".hydra"), "finished", "no .hydra/", "skip"),
    "hydra_write_hit_a_full_disk": (_hydra_write_stopped, "unfinished",
                                    "Hydra's write of .hydra/ stopped after config.yaml (a full disk?)", "run"),
    "job_folder_a_symlink": (_folder_a_link, "corrupt", "the job folder is a symbolic link", "keep"),
    "job_folder_a_file": (lambda j: (shutil.rmtree(j), j.write_text("")), "corrupt",
                          "the job folder is a regular file, not a folder", "keep"),
    "job_folder_a_fifo": (lambda j: (shutil.rmtree(j), os.mkfifo(j)), "corrupt",
                          "the job folder is a FIFO (named pipe), not a folder", "keep"),
    "error_not_an_object": (lambda j: ((j / "metrics.json").unlink(), (j / "error.json").write_text('"boom"')),
                            "corrupt", "error.json holds a JSON str, not an object", "run"),
    "result_npz_gone": (lambda j: (j / "result.npz").unlink(), "corrupt", "result.npz is missing", "run"),
    "result_npz_truncated": (lambda j: _truncate(j / "result.npz"), "corrupt", "result.npz cannot be read", "run"),
    "result_npz_is_a_fifo": (lambda j: _fifo(j / "result.npz"), "corrupt", "is a FIFO", "run"),
    "result_npz_of_another_run": (_other_npz, "mixed", "result.npz is from run", "run"),
    "result_npz_bytes_altered": (lambda j: alter_x_hat(j / "result.npz"), "damaged",
                                 "result.npz is damaged: its SHA-256 is", "run"),
    "result_npz_resaved": (_x_hat_resaved, "damaged", "result.npz is damaged: its SHA-256 is", "run"),
    "metrics_values_changed": (lambda j: _rewrite(j / "metrics.json", rel_error=1e-9), "damaged",
                               "metrics.json is damaged", "run"),
    "run_json_deleted": (lambda j: (j / "run.json").unlink(), "damaged",
                         "run.json is missing: it holds the SHA-256 of the job's files", "run"),
    "run_json_hashes_not_a_mapping": (lambda j: _rewrite(j / "run.json", sha256=["x"]), "damaged",
                                      "run.json's sha256 is not a mapping", "run"),
    "hashes_never_recorded": (_hashes_never_recorded, "unfinished",
                              "SHA-256 of the files were never recorded in run.json", "run"),
    "run_json_of_another_run": (lambda j: _rewrite(j / "run.json", run_id=new_run_id()), "mixed",
                                "two runs wrote this folder", "run"),
    "metrics_of_other_overrides": (
        lambda j: (j / ".hydra" / "overrides.yaml").write_text("- network.n=400\n- noise=gaussian\n- plot=false\n- seed=1\n"),
        "stale", "but .hydra/overrides.yaml says [network.n=400", "keep"),
    "metrics_of_another_config": (
        lambda j: (j / ".hydra" / "config.yaml").write_text((j / ".hydra" / "config.yaml").read_text()
                                                           .replace("lam: 1.0e-06", "lam: 0.001")),
        "stale", "another config", "keep"),
    "metrics_without_identity": (lambda j: write_json(j / "metrics.json", {"status": "finished", "rel_error": 0.5}),
                                 "stale", "carries no run identity", "run"),
    "figure_never_drawn": (_figure_never_drawn, "unfinished", "field.png was never drawn", "run"),
    "killed_before_metrics": (_killed, "unfinished", "no process holds its lock: it was killed", "run"),
    "running_now": (_running, "unfinished", f"running now: pid {os.getpid()} on this machine", "keep"),
    "folder_never_made": (lambda j: shutil.rmtree(j), "missing", "no folder yet", "run"),
}


@contextlib.contextmanager
def _no_hang(seconds=20):
    """Fail instead of hanging (a FIFO opened for reading blocks until a writer comes)."""
    def alarm(signum, frame):
        raise TimeoutError(f"blocked for {seconds} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_damaged_job_folders_are_named_never_finished(sweep, damage):
    hurt, status, words, action = DAMAGES[damage]
    hurt(sweep / "1")
    with _no_hang():
        res = collect_mod.collect(sweep, plot=False)
    by = {j.path.name: j for j in res["jobs"]}
    assert by["0"].status == "finished"
    assert (by["1"].status, by["1"].action) == (status, action), (by["1"].status, by["1"].problem)
    assert words in by["1"].problem
    finished = 2 if status == "finished" else 1
    assert res["counts"][status] == (finished if status == "finished" else 1)
    assert res["counts"]["finished"] == finished
    # the tables are written whatever the folder holds, with the reason in jobs.csv
    rows = list(csv.DictReader(open(sweep / "jobs.csv", newline="")))
    assert {r["job"]: r["status"] for r in rows} == {"0": "finished", "1": status}
    one = next(r for r in rows if r["job"] == "1")
    assert words in one["problem"] and one["resume"] == action
    (g,) = res["groups"]
    assert g["rel_error_n"] == finished  # only the good jobs are averaged
    text = collect_mod.report(res, sweep, 0.95)
    assert status in text and words in text
    assert ("would rerun 1 job(s): 1" in text) == (action == "run")
    assert ("a resume leaves 1 folder(s) as they are (1)" in text) == (action == "keep")
    incomplete = 0 if status == "finished" else 1
    assert collect_mod.main([str(sweep), "--no-plot"]) == incomplete
    assert collect_mod.main([str(sweep), "--no-plot", "--allow-incomplete"]) == 0


def _resume_ident(job: Path) -> JobIdentity:
    """The identity a resume of the same sweep gives this job (as Hydra composes it again)."""
    run = json.loads((job / "run.json").read_text()) if (job / "run.json").is_file() else \
        json.loads(next((job / "previous").rglob("run.json")).read_text())
    return JobIdentity(new_run_id(), run["overrides"], run["config_hash"])


# Damages a resume meets as collect does (a resume's Hydra rewrites .hydra/ before it looks).
RESUME_SEES = [d for d in DAMAGES if not d.startswith(("overrides", "hydra", "metrics_of", "job_folder",
                                                       "folder_never", "running"))]


@pytest.mark.parametrize("damage", RESUME_SEES)
def test_resume_and_collect_decide_alike(sweep, damage):
    """One function decides: what collect says a resume does is what the resume does."""
    ident = _resume_ident(sweep / "1")
    DAMAGES[damage][0](sweep / "1")
    with _no_hang():
        job = collect_mod.classify(sweep / "1")
        decision, _, why = resume_decision(sweep / "1", ident)
    assert {"skip": "skip", "run": "run", "keep": "refuse"}[job.action] == decision, (job.problem, why)
    assert decision == {"skip": "skip", "run": "run", "keep": "refuse"}[DAMAGES[damage][3]]


def test_a_job_left_by_a_launch_with_other_config_files_is_stale(sweep):
    """A sweep rerun with other config files (T = 45 instead of 50) and stopped after job 0: the
    old job 1 agrees with its own .hydra/, but not with what the latest launch asked for."""
    h = [json.loads((sweep / n / "run.json").read_text())["config_hash"] for n in ("0", "1")]
    write_json(sweep / SWEEP_RECORD, {"jobs": OVERRIDES, "config_hashes": [h[0], "0123456789abcdef"]})
    res = collect_mod.collect(sweep, plot=False)
    by = {j.path.name: j for j in res["jobs"]}
    assert by["0"].status == "finished"
    assert (by["1"].status, by["1"].action) == ("stale", "keep")
    assert f"another config (hash {h[1]}) than the latest launch of this sweep asks for" in by["1"].problem
    assert res["groups"][0]["rel_error_n"] == 1
    # the resume of that launch (its job 1 has the new config's hash) decides the same
    run = json.loads((sweep / "1" / "run.json").read_text())
    ident = JobIdentity(new_run_id(), run["overrides"], "0123456789abcdef")
    assert resume_decision(sweep / "1", ident)[0] == "refuse"


def test_config_hash_is_of_the_resolved_config():
    base = {"T": 50.0, "network": {"kind": "grid", "n": 100}, "resume": False}
    assert config_hash(base) == config_hash({**base, "resume": True, "hydra": {"x": 1}})  # ignored keys
    assert config_hash(base) == config_hash(dict(reversed(list(base.items()))))  # order
    assert config_hash(base) != config_hash({**base, "T": 45.0})
    assert config_hash(base) != config_hash({**base, "network": {"kind": "grid", "n": 400}})


def test_a_job_stopped_without_a_record_on_a_full_disk_says_so(sweep, monkeypatch):
    _killed(sweep / "1")
    real = shutil.disk_usage
    monkeypatch.setattr(shutil, "disk_usage", lambda p: real(p)._replace(free=0))
    job = collect_mod.classify(sweep / "1")
    assert job.status == "unfinished" and "the disk is full now (0 bytes free)" in job.problem


def test_status_of_a_folder_with_nothing_yet(tmp_path):
    st = folder_status(tmp_path / "nope")
    assert (st.status, st.action) == ("missing", "run")
    (tmp_path / "job").mkdir()
    st = folder_status(tmp_path / "job")
    assert st.status == "corrupt" and "no .hydra/" in st.reason and st.action == "run"


def test_a_metric_written_as_null_is_counted_apart(sweep):
    _rewrite_result(sweep / "0", rel_error=None)  # NaN on disk is null
    (g,) = collect_mod.collect(sweep, plot=False)["groups"]
    assert (g["rel_error_n"], g["rel_error_nonfinite"]) == (1, 1)
    assert g["rel_error_mean"] == _metrics(sweep / "1")["rel_error"]
    assert (g["rmse_n"], g["rmse_nonfinite"]) == (2, 0)
    assert "(1 non-finite)" in collect_mod.report(collect_mod.collect(sweep, plot=False), sweep, 0.95)


def test_unconverged_jobs_are_flagged_and_left_out_unless_asked(sweep):
    _rewrite_result(sweep / "0", converged=False)
    res = collect_mod.collect(sweep, plot=False)
    (g,) = res["groups"]
    assert (g["jobs"], g["unconverged"], g["used"], g["rel_error_n"]) == (2, 1, 1, 1)
    assert g["rel_error_mean"] == _metrics(sweep / "1")["rel_error"]
    text = collect_mod.report(res, sweep, 0.95)
    assert "1 finished job(s) did not converge, left out of the means" in text
    assert "unconverged 0" in text
    (g,) = collect_mod.collect(sweep, plot=False, include_unconverged=True)["groups"]
    assert (g["used"], g["rel_error_n"]) == (2, 2)
    vals = [_metrics(sweep / n)["rel_error"] for n in ("0", "1")]
    assert g["rel_error_mean"] == pytest.approx(np.mean(vals), rel=1e-12)
    assert collect_mod.main([str(sweep), "--no-plot"]) == 0  # unconverged but finished


def test_previous_runs_moved_aside_are_not_jobs(sweep):
    moved = move_aside(sweep / "1")
    assert moved.parent.name == "previous" and (moved / "metrics.json").is_file()
    assert not (sweep / "1" / "metrics.json").exists() and (sweep / "1" / ".hydra").is_dir()
    res = collect_mod.collect(sweep, plot=False)
    assert [(j.path.name, j.status) for j in res["jobs"]] == [("0", "finished"), ("1", "unfinished")]


def test_resume_decision(sweep):
    run = json.loads((sweep / "0" / "run.json").read_text())
    same = JobIdentity(new_run_id(), run["overrides"], run["config_hash"])
    assert resume_decision(sweep / "0", same)[0] == "skip"
    other = JobIdentity(new_run_id(), normalise_overrides(["network.n=25"]), run["config_hash"])
    decision, _, why = resume_decision(sweep / "0", other)
    assert decision == "refuse" and "overrides [network.n=16" in why and "says [network.n=25]" in why
    edited = JobIdentity(new_run_id(), run["overrides"], "0" * 16)
    assert resume_decision(sweep / "0", edited)[0] == "refuse"
    (sweep / "0" / "result.npz").unlink()
    assert resume_decision(sweep / "0", same)[:1] == ("run",)


# ------------------------------------------------- the content hashes of a finished run
def test_run_json_holds_the_sha256_of_every_file_of_the_result(sweep):
    import hashlib

    run, m = json.loads((sweep / "0" / "run.json").read_text()), _metrics(sweep / "0")
    assert set(run["sha256"]) == {*m["files"], "metrics.json"} == {"result.npz", "metrics.json"}
    for name, digest in run["sha256"].items():
        assert digest == hashlib.sha256((sweep / "0" / name).read_bytes()).hexdigest(), name
    assert m["content_hashes"] == "run.json" and run["run_id"] == m["run_id"]


def test_bytes_altered_inside_x_hat_fail_its_crc_and_the_job_is_damaged(sweep):
    job = sweep / "1"
    before = np.load(job / "result.npz")["x_hat"]
    alter_x_hat(job / "result.npz")
    with pytest.raises(zipfile.BadZipFile, match="CRC"):
        np.load(job / "result.npz")["x_hat"]
    assert collect_mod._npz_run_id(job / "result.npz")[0] == _metrics(job)["run_id"]  # still reads
    st = folder_status(job)
    assert (st.status, st.action) == ("damaged", "run") and st.reason.startswith("result.npz is damaged")
    # the other way: a valid zip of the same run with another estimate, readable without error
    _hydra_job(tmp := sweep.parent / "again", 0, OVERRIDES[0])
    _x_hat_resaved(tmp)
    assert np.abs(np.load(tmp / "result.npz")["x_hat"] - before).max() > 0
    assert folder_status(tmp).status == "damaged"


def test_a_resume_runs_a_damaged_job_again_and_keeps_the_damaged_files(sweep):
    job = sweep / "1"
    ident = _resume_ident(job)
    old_id = _metrics(job)["run_id"]
    alter_x_hat(job / "result.npz")
    decision, _, why = resume_decision(job, ident)
    assert decision == "run" and "damaged: result.npz is damaged" in why
    with initialize_config_dir(config_dir=str(config_dir()), version_base="1.3", job_name="test"):
        cfg = compose(config_name="config", overrides=OVERRIDES[1])
    run_job(to_config(cfg), job, ident)  # what the resume runs: start_job moves the old files aside
    assert folder_status(job).status == "finished" and _metrics(job)["run_id"] != old_id
    np.load(job / "result.npz")["x_hat"]  # reads again
    (aside,) = (job / "previous").iterdir()
    assert aside.name == old_id and (aside / "result.npz").is_file()


def test_an_older_run_without_hashes_is_finished_but_unverified(sweep, capsys):
    for n in ("0", "1"):  # as an older version left them: no hashes, no mark in metrics.json
        _hashes_never_recorded(sweep / n)
        m = _metrics(sweep / n)
        m.pop("content_hashes")
        write_json(sweep / n / "metrics.json", m)
    res = collect_mod.collect(sweep, plot=False)
    assert [(j.status, j.action) for j in res["jobs"]] == [("finished", "skip")] * 2
    assert all(j.problem.startswith("unverified: run.json holds no SHA-256") for j in res["jobs"])
    text = collect_mod.report(res, sweep, 0.95)
    assert "2 finished job(s) are unverified" in text
    assert not any(ln.startswith("  finished") for ln in text.splitlines())  # one line, not one each
    assert collect_mod.main([str(sweep), "--no-plot"]) == 0


@pytest.mark.parametrize("make, words", [
    (lambda p: p.write_text("x"), "is a regular file, not a sweep folder"),
    (os.mkfifo, "is a FIFO (named pipe), not a sweep folder"),
    (lambda p: p.symlink_to(p.parent / "gone"), "is a dangling symbolic link"),
])
def test_collect_on_what_is_not_a_folder_says_what_it_is(tmp_path, make, words):
    make(tmp_path / "sweep")
    with _no_hang(), pytest.raises(SystemExit) as e:
        collect_mod.main([str(tmp_path / "sweep")])
    assert str(e.value).startswith(f"torchfield-collect: {tmp_path / 'sweep'} {words}")
    assert str(e.value).endswith("not a sweep folder")


def test_identity_ignores_resume_and_order():
    assert normalise_overrides(["seed=1", "network=chain", "resume=true"]) == ["network=chain", "seed=1"]
    with pytest.raises(TypeError, match="list of 'key=value' strings"):
        normalise_overrides({"a": 1})


# ---------------------------------------------------------- groups over seeds, intervals
def _fake_job(root: Path, num: int, overrides: list[str], metrics: dict | None = None, error=None):
    """A job folder with a consistent identity but no result.npz (metrics.json lists no files)."""
    job = root / str(num)
    (job / ".hydra").mkdir(parents=True)
    (job / ".hydra" / "overrides.yaml").write_text("".join(f"- {o}\n" for o in overrides))
    ident = {"run_id": new_run_id(), "overrides": overrides}
    if metrics is not None:
        write_json(job / "metrics.json", {"status": "finished", **ident, **metrics})
    if error is not None:
        write_json(job / "error.json", {"status": "failed", **ident, "type": "ValueError", "message": error})
    return job


def test_collect_groups_over_seeds_with_t_intervals(tmp_path):
    rng = np.random.default_rng(0)
    errs = {(net, ratio): rng.uniform(0.01, 0.9, size=5) for net in ("chain", "grid") for ratio in (0.1, 0.3)}
    # job numbers as Hydra's basic sweeper gives them: the product, first key slowest
    jobs = [(net, ratio, seed) for net in ("chain", "grid") for ratio in (0.1, 0.3, 0.5) for seed in range(5)]
    for num, (net, ratio, seed) in enumerate(jobs):
        ovs = [f"network={net}", f"sensors.ratio={ratio}", f"seed={seed}"]
        if ratio != 0.5:
            _fake_job(tmp_path, num, ovs, {"network": net, "N": 100, "ratio": ratio, "rmse": 0.1,
                                           "rel_error": float(errs[net, ratio][seed]), "seconds": 1.0,
                                           "converged": True})
        elif net == "grid" and seed == 0:
            _fake_job(tmp_path, num, ovs, error="bad things")
        elif net == "grid" and seed == 1:
            _fake_job(tmp_path, num, ovs)  # killed mid-run
        # the other ratio-0.5 jobs never got a folder
    (tmp_path / "multirun.yaml").write_text(
        "hydra:\n  overrides:\n    task:\n    - network=chain,grid\n    - sensors.ratio=0.1,0.3,0.5\n"
        "    - seed=range(5)\n")

    res = collect_mod.collect(tmp_path)
    assert res["counts"] == {"finished": 20, "failed": 1, "unfinished": 1, "stale": 0, "mixed": 0,
                             "corrupt": 0, "damaged": 0, "missing": 8}
    assert res["expected"] == 30
    rows = list(csv.DictReader(open(tmp_path / "jobs.csv", newline="")))
    assert len(rows) == 30  # one row per job, the missing ones included
    assert [r["error"] for r in rows if r["status"] == "failed"] == ["ValueError: bad things"]
    missing = sorted((r["network"], r["sensors.ratio"], r["seed"]) for r in rows if r["status"] == "missing")
    assert missing == sorted([("chain", "0.5", str(s)) for s in range(5)] +
                             [("grid", "0.5", str(s)) for s in range(2, 5)])
    groups = {(g["network"], g["sensors.ratio"]): g for g in csv.DictReader(open(tmp_path / "groups.csv", newline=""))}
    assert len(groups) == 4
    from scipy import stats

    for (net, ratio), e in errs.items():
        g = groups[net, str(ratio)]
        assert int(g["rel_error_n"]) == 5 and int(g["jobs"]) == 5
        assert float(g["rel_error_mean"]) == pytest.approx(e.mean())
        lo, hi = stats.t.interval(0.95, 4, loc=e.mean(), scale=stats.sem(e))
        assert (float(g["rel_error_ci_low"]), float(g["rel_error_ci_high"])) == (pytest.approx(lo), pytest.approx(hi))
    assert (tmp_path / "error_vs_ratio.png").is_file()

    text = collect_mod.report(res, tmp_path, 0.95)
    assert "22 job folders in" in text and "20 finished, 1 failed, 1 unfinished" in text
    assert "the sweep asked for 30 jobs: 8 have no folder yet" in text
    assert collect_mod.main([str(tmp_path), "--no-plot"]) == 1


def test_collect_empty_folder_is_a_clear_error(tmp_path):
    with pytest.raises(SystemExit, match="no Hydra job folders"):
        collect_mod.main([str(tmp_path)])
    with pytest.raises(SystemExit, match="no such sweep folder"):
        collect_mod.main([str(tmp_path / "nope")])


def test_a_foreign_multirun_yaml_does_not_crash(tmp_path):
    _fake_job(tmp_path, 0, ["seed=0"], {"rel_error": 0.1})
    (tmp_path / "multirun.yaml").write_text("- just\n- a list\n")
    res = collect_mod.collect(tmp_path, plot=False)
    assert res["expected"] is None and res["counts"]["finished"] == 1


def test_npz_run_id_reads_one_member(tmp_path):
    write_npz(tmp_path / "r.npz", run_id=np.array("abc"), big=np.zeros(10))
    assert collect_mod._npz_run_id(tmp_path / "r.npz") == ("abc", "")
    with zipfile.ZipFile(tmp_path / "r.npz") as z:
        assert set(z.namelist()) == {"run_id.npy", "big.npy"}


# ------------------------------------------- a full disk, a read-only folder, a closed pipe
@pytest.mark.parametrize("error, words", [
    (OSError(errno.ENOSPC, "No space left on device"), "No space left on device (OSError, errno 28)"),
    (PermissionError(errno.EACCES, "Permission denied"), "Permission denied (PermissionError, errno 13)"),
])
def test_collect_on_a_full_disk_or_a_read_only_folder_reports_and_says_what_was_not_written(
        sweep, monkeypatch, capsys, error, words):
    def fail(path, text):
        raise error

    monkeypatch.setattr(collect_mod, "write_text", fail)
    assert collect_mod.main([str(sweep), "--no-plot", "--allow-incomplete"]) == 1
    out = capsys.readouterr()
    lines = out.out.splitlines()
    assert lines[0].endswith("2 finished, 0 failed, 0 unfinished")  # the summary comes first
    assert f"error: jobs.csv not written: {words}" in lines and f"error: groups.csv not written: {words}" in lines
    assert not any(ln.startswith("wrote ") for ln in lines) and "Traceback" not in out.err


def test_collect_into_a_pipe_closed_early_exits_quietly(sweep, monkeypatch):
    r, w = os.pipe()
    os.close(r)  # `| head` has read what it wanted and gone
    saved = os.dup(1)
    try:
        with open(w, "w", closefd=True) as pipe:
            os.dup2(pipe.fileno(), 1)
            monkeypatch.setattr("sys.stdout", open(1, "w", closefd=False))
            assert collect_mod.main([str(sweep), "--no-plot"]) == 0
    finally:
        os.dup2(saved, 1)
        os.close(saved)

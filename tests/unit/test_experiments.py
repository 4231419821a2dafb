"""`upaa experiment pushing|hrc|sweep|varying` on shortened point-mass runs: files, fields, figures."""

import json

import numpy as np
import pytest
from matplotlib.figure import Figure

from upaa.services.cli import main

PM = ["--env", "pointmass", "--quiet"]
SHORT = ["--set", "task.distance=0.3"]
SUMMARY_FIELDS = {"controller", "median_abs_eps", "peak_requested_power_w", "mean_gamma_last_2s", "vetoed"}


@pytest.fixture
def figures(monkeypatch):
    """Every Figure saved during the test, captured as savefig is called."""
    saved: dict[str, Figure] = {}
    original = Figure.savefig

    def spy(self, fname, *args, **kwargs):
        saved[str(fname).rsplit("/", 1)[-1]] = self
        return original(self, fname, *args, **kwargs)

    monkeypatch.setattr(Figure, "savefig", spy)
    return saved


def check_figures(out, figures, names):
    for name in names:
        path = out / name
        assert path.stat().st_size > 5000, name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        fig = figures[name]
        axes = [ax for ax in fig.axes if ax.has_data()]
        assert axes, name
        for ax in axes:
            assert ax.get_title(), (name, "title")
            assert ax.get_ylabel(), (name, "ylabel")
        assert any(ax.get_xlabel() for ax in axes), (name, "xlabel")
        assert any(ax.get_legend() for ax in axes) or name == "fig5.png", (name, "legend")


def check_manifest(out, runs):
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "complete"
    assert m["upaa_version"] and "git_commit" in m
    for name in runs:
        entry = m["runs"][name]
        assert len(entry["config_hash"]) == 16 and entry["config"]["robot"]["env"] == "pointmass"
    return m


def test_pushing(tmp_path, figures, capsys):
    out = tmp_path / "push"
    assert main(["experiment", "pushing", "--out", str(out), *PM, *SHORT]) == 0
    for name in ("standard", "vaa", "upaa"):
        summary = json.loads((out / f"{name}.json").read_text())
        assert set(summary) >= SUMMARY_FIELDS and summary["controller"] == name
        with np.load(out / f"{name}.npz") as series:
            assert {"t", "eps", "p_plus", "gamma_star", "kd"} <= set(series.files)
    table = (out / "results.md").read_text()
    assert "| median_abs_eps |" in table and "| standard | vaa | upaa |" in table
    check_figures(out, figures, ["fig3.png", "fig4.png", "fig5.png"])
    check_manifest(out, ["standard", "vaa", "upaa"])
    # a rerun with --resume reloads the finished runs
    capsys.readouterr()
    assert main(["experiment", "pushing", "--out", str(out), "--resume", "--env", "pointmass", *SHORT]) == 0
    assert capsys.readouterr().err.count("finished earlier") == 3


def test_hrc(tmp_path, figures):
    out = tmp_path / "hrc"
    sets = ["task.distance=0.6", "scenario.human_start_s=1.0", "scenario.human_ramp_s=0.5",
            "scenario.human_hold_s=1.0", "scenario.human_release_s=0.5",
            "scenario.human_peak_n=120"]  # fmt: skip
    argv = ["experiment", "hrc", "--out", str(out), *PM, "--bisect-steps", "1"]
    assert main([*argv, *(a for s in sets for a in ("--set", s))]) == 0
    report = json.loads((out / "hrc.json").read_text())
    for name in ("vaa", "upaa"):
        c = report["controllers"][name]
        assert {"reversed", "vetoed", "human_at_reversal_n", "max_kp", "max_w_ff_n", "threshold"} <= set(c)
        assert {"lo_n", "hi_n"} <= set(c["threshold"])
    assert "more_compliant" in report and "| controller |" in (out / "hrc.md").read_text()
    check_figures(out, figures, ["fig8.png"])
    m = check_manifest(out, ["vaa", "upaa"])
    peaks = {n: r["config"]["scenario"]["human_peak_n"] for n, r in m["runs"].items() if "_peak_" in n}
    assert len(peaks) >= 2 and all(float(n.split("_")[-1][:-1]) == p for n, p in peaks.items()), peaks


def test_sweep(tmp_path, figures):
    out = tmp_path / "sweep"
    argv = ["experiment", "sweep", "--out", str(out), *PM, "--masses", "1,2", "--frictions", "0.3",
            "--laws", "headroom", "--set", "task.distance=0.4"]  # fmt: skip
    assert main(argv) == 0
    report = json.loads((out / "sweep.json").read_text())
    assert len(report["cases"]) == 2
    assert {"mean_p_plus_w", "mean_applied_w", "need_w", "kd", "mean_gamma", "median_abs_eps"} <= set(
        report["cases"][0]
    )
    assert set(report["verdict"]) == {"headroom"}
    assert "| headroom |" in (out / "sweep.md").read_text()
    check_figures(out, figures, ["sweep_power.png", "sweep_error.png"])
    check_manifest(out, ["headroom_m1_mu0.3", "headroom_m2_mu0.3"])


def test_sweep_jobs_gives_the_serial_results_and_resumes(tmp_path, capsys):
    grid = ["--env", "pointmass", "--masses", "1,2", "--frictions", "0.3,0.5", "--laws", "headroom",
            "--set", "task.distance=0.3", "--quiet"]  # fmt: skip
    serial, parallel = tmp_path / "serial", tmp_path / "parallel"
    assert main(["experiment", "sweep", "--out", str(serial), *grid]) == 0
    assert main(["experiment", "sweep", "--out", str(parallel), "--jobs", "2", *grid]) == 0
    cases = [json.loads((d / "sweep.json").read_text())["cases"] for d in (serial, parallel)]
    assert len(cases[0]) == 4 and cases[0] == cases[1]  # the same numbers, in the same order
    for name in ("headroom_m1_mu0.3", "headroom_m2_mu0.5"):
        with np.load(serial / f"{name}.npz") as a, np.load(parallel / f"{name}.npz") as b:
            assert a.files == b.files and all(np.array_equal(a[k], b[k]) for k in a.files)  # bit for bit
    walls = {n: r["wall_s"] for n, r in json.loads((parallel / "manifest.json").read_text())["runs"].items()}
    assert len(walls) == 4
    capsys.readouterr()
    assert main(["experiment", "sweep", "--out", str(parallel), "--jobs", "2", "--resume", *grid[:-1]]) == 0
    assert "4 run(s) finished earlier, reloaded" in capsys.readouterr().err
    runs = json.loads((parallel / "manifest.json").read_text())["runs"]
    assert {n: r["wall_s"] for n, r in runs.items()} == walls  # nothing ran again
    assert json.loads((parallel / "sweep.json").read_text())["cases"] == cases[0]


def test_sweep_jobs_must_be_a_whole_number_of_at_least_one(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["experiment", "sweep", "--jobs", "0"])
    assert exc.value.code == 2 and "--jobs must be a whole number >= 1, got '0'" in capsys.readouterr().err


def test_a_bad_argument_fails_clearly_and_marks_the_manifest(tmp_path, capsys):
    out = tmp_path / "bad"
    assert main(["experiment", "sweep", "--out", str(out), *PM, "--masses", "1,heavy"]) == 2
    assert "expected comma-separated numbers, got '1,heavy'" in capsys.readouterr().err
    assert json.loads((out / "manifest.json").read_text())["status"] == "failed"


def test_interrupt_keeps_finished_runs(tmp_path, monkeypatch):
    import upaa.services.experiments.base as base

    real, calls = base.run_inprocess, []

    def interrupt_second(cfg, progress=None):
        calls.append(cfg.controller.kind)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(cfg, progress)

    monkeypatch.setattr(base, "run_inprocess", interrupt_second)
    out = tmp_path / "int"
    assert main(["experiment", "pushing", "--out", str(out), *PM, *SHORT]) == 130
    m = json.loads((out / "manifest.json").read_text())
    assert m["status"] == "interrupted" and list(m["runs"]) == ["standard"]
    assert (out / "standard.json").exists() and (out / "standard.npz").exists()


def test_varying(tmp_path, figures):
    out = tmp_path / "varying"
    argv = ["experiment", "varying", "--out", str(out), *PM, "--set", "task.distance=1.0",
            "--set", "task.speed=0.1"]  # fmt: skip
    assert main(argv) == 0
    report = json.loads((out / "varying.json").read_text())
    assert report["sets"][-2:] == [
        "scenario.friction_patches=[[0.25, 0.5, 0.6]]",
        "scenario.mass_steps=[[7.5, 2.0]]",
    ]
    upaa = report["changes"]["upaa"]
    assert [c["kind"] for c in upaa] == ["patch_start", "patch_end", "mass_step"]
    assert {"p_plus_settle_s", "p_plus_overshoot_pct", "mean_gamma_settled", "peak_requested_power_w"} <= set(
        upaa[0]
    )
    assert set(report["targets"]) == {"upaa", "upaa_literal"}
    targets = {"p_plus_within_20pct_in_10s", "p_plus_never_above_p_max", "gamma_back_to_0_9_in_10s",
               "p_plus_down_after_the_patch"}  # fmt: skip
    assert set(report["targets"]["upaa"]) == targets
    table = (out / "varying.md").read_text()
    assert "| upaa | mass_step | 2 -> 4 kg |" in table and "| upaa_literal |" in table
    check_figures(out, figures, ["varying.png"])
    assert (out / "varying.png").stat().st_size < 1_000_000
    check_manifest(out, ["standard", "vaa", "upaa", "upaa_literal"])

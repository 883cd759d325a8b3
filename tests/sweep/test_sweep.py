"""`cfkit sweep` and `cfkit report` on the tiny dataset: grids parsed and paired, trials run here and on a local
Ray, a rerun that trains nothing, a failed trial that stops nothing, and Table I read back from results.csv."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from cfkit.cli import main
from cfkit.errors import InputError
from cfkit.sweep.grid import Sweep, load_sweep
from cfkit.sweep.report import build_report
from cfkit.sweep.runner import RESULTS_FILE, read_results, run_sweep

ROOT = Path(__file__).resolve().parents[2]


def grid_file(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "grid.yaml"
    path.write_text(text, encoding="utf-8")
    return path


def tiny_grid(tmp_path: Path, dataset: Path, rows: str, seeds: int = 2) -> Path:
    return grid_file(tmp_path, f"dataset: {dataset}\nseeds: {seeds}\ntrain: {{epochs: 1, subset_seed: 0, batch: 32}}\n"
                               f"rows:\n{rows}")


def test_a_grid_is_the_product_of_its_lists_and_each_ledp_row_is_paired_with_its_bas(tmp_path):
    sweep = load_sweep(grid_file(tmp_path, "dataset: data\nseeds: [3, 5]\ntrain: {epochs: 2}\n"
                                           "rows: [{name: UB, strategy: ub}]\n"
                                           "grid: {strategy: [bas, ledp], lambda: [0.01, 0.001], "
                                           "labeled_fraction: [0.1, 0.3]}\n"))
    names = [r.name for r in sweep.rows]
    # In the product's order; bas ignores lambda: one BAS row per share, and four LED-P rows.
    assert names == ["UB", "BAS-10", "BAS-30", "LED-P-10 lambda 0.01", "LED-P-30 lambda 0.01",
                     "LED-P-10 lambda 0.001", "LED-P-30 lambda 0.001"]
    bases = {r.name: r.base for r in sweep.rows}
    assert bases["LED-P-30 lambda 0.001"] == "BAS-30" and bases["LED-P-10 lambda 0.01"] == "BAS-10"
    assert bases["UB"] is None and all(r.options["epochs"] == 2 for r in sweep.rows)
    assert sweep.dataset == tmp_path / "data"  # relative to the grid file
    trials = sweep.trials()
    assert len(trials) == 14 and [t.seed for t in trials[:7]] == [3] * 7
    assert trials[-1].id == "ub-s5"  # the paired rows first within a seed


def test_a_row_may_have_its_own_seeds_and_paths_are_the_grids(tmp_path):
    sweep = load_sweep(grid_file(tmp_path, "dataset: data\nseeds: 2\n"
                                           "synthetic: {count: 40, distance_range: [0.2, 0.5]}\n"
                                           "rows: [{name: BAS, strategy: bas, seeds: [0, 1, 2, 3]},\n"
                                           "       {name: LED-P, strategy: ledp, base: BAS, seeds: 4},\n"
                                           "       {name: EDNN, strategy: ednn},\n"
                                           "       {name: CLIP, strategy: clip, encoder_weights: w/clip}]\n"))
    ids = [t.id for t in sweep.trials()]
    assert [i for i in ids if i.startswith("ednn")] == ["ednn-s0", "ednn-s1"]  # the grid's seeds
    assert [i for i in ids if i.startswith("bas")] == [f"bas-s{s}" for s in range(4)]
    assert sweep.synthetic == {"count": 40, "distance_range_m": [0.2, 0.5]}
    assert next(r for r in sweep.rows if r.name == "CLIP").options["encoder_weights"] == str(tmp_path / "w/clip")
    assert [t.id for t in sweep.first_seeds(1).trials()] == ["bas-s0", "led-p-s0", "ednn-s0", "clip-s0"]
    assert Sweep.from_dict(sweep.to_dict()) == sweep  # sweep.json keeps the rows' seeds and the synthetic block


@pytest.mark.parametrize(("text", "message"), [
    ("dataset: d\nrows: [{name: A, strategy: ledp, lamda: 0.1}]\n", "unknown train option 'lamda'.*did you mean lam"),
    ("dataset: d\nrow: []\n", "unknown key 'row'; did you mean rows"),
    ("dataset: d\nrows: [{name: A, strategy: bas, lambda: 0.1}]\n", "row 'A': --lambda applies to ledp only"),
    ("dataset: d\nrows: [{name: A, strategy: ledp, base: B}]\n", "compared with 'B', which is no row"),
    ("rows: [{name: A, strategy: ub}]\n", "needs a dataset or a recipe"),
    ("dataset: d\nseeds: 0\nrows: [{name: A, strategy: ub}]\n", "seeds: must be at least 1"),
    ("dataset: d\nrows: [{name: A, strategy: ub}, {name: A, strategy: bas}]\n", "A appear more than once"),
    ("dataset: d\nrows: [{name: A, strategy: ednn}]\n", "row 'A': ednn pre-trains on a synthetic set"),
    ("dataset: d\nsynthetic: {size: 96}\nrows: [{name: A, strategy: ednn}]\n", "unknown option 'size' in synthetic"),
])
def test_a_bad_grid_is_one_line_naming_what_is_wrong(tmp_path, text, message):
    with pytest.raises(InputError, match=message):
        load_sweep(grid_file(tmp_path, text))


def test_the_shipped_grids_parse():
    for path in sorted((ROOT / "experiments").glob("*.yaml")):
        sweep = load_sweep(path)
        assert sweep.trials(), path
        assert all(r.base for r in sweep.rows if r.strategy == "ledp"), f"{path}: an LED-P row without its BAS"


def test_a_sweep_runs_resumes_records_a_failure_and_reports(tiny_dataset, tmp_path, capsys):
    rows = ("  - {name: DUMMY, strategy: dummy, epochs: 1}\n"
            "  - {name: BAS, strategy: bas, labeled: 60}\n"
            "  - {name: LED-P, strategy: ledp, labeled: 60, lambda: 0.001, base: BAS}\n"
            "  - {name: UB, strategy: ub}\n"
            "  - {name: TOO-MANY, strategy: bas, labeled: 100000}\n")  # more labels than T_l holds: fails
    grid = tiny_grid(tmp_path, tiny_dataset, rows)
    out = tmp_path / "sweep"
    assert main(["sweep", str(grid), "--out", str(out), "--jobs", "1", "--mlflow", "off"]) == 1  # a failure: exit 1
    err = capsys.readouterr().err
    assert "failed: too-many-s0:" in err and "Traceback" not in err
    results = read_results(out)
    assert [r["trial"] for r in results] == ["bas-s0", "led-p-s0", "dummy-s0", "ub-s0", "too-many-s0",
                                             "bas-s1", "led-p-s1", "dummy-s1", "ub-s1", "too-many-s1"]
    done = [r for r in results if r["status"] == "done"]
    assert len(done) == 8 and all(0.0 <= float(r["p30"]) <= 1.0 for r in done)
    assert all(0.0 <= float(r["p30_barycenter"]) <= 1.0 and r["held_out"] == "" for r in done)
    assert {r["trial"] for r in results if r["status"] == "failed"} == {"too-many-s0", "too-many-s1"}
    assert all("labelled" in r["error"] or "labeled" in r["error"] for r in results if r["status"] == "failed")
    assert (out / "trials" / "led-p-s1" / "eval.json").is_file()  # an ordinary run directory
    led = next(r for r in done if r["trial"] == "led-p-s1")
    assert led["base"] == "BAS" and float(led["lam"]) == 0.001 and led["seed"] == "1"

    # Again: nothing trains (the finished trials are skipped), the failures are retried and fail again.
    weights = out / "trials" / "bas-s0" / "model.pt"
    before = weights.stat().st_mtime_ns
    sweep = load_sweep(grid)
    result = run_sweep(sweep, out, jobs=1)
    assert (result.skipped, result.done, result.failed) == (8, 0, 2) and weights.stat().st_mtime_ns == before

    report = build_report(out)
    table = report.markdown
    assert "| LED-P | T_l + T_u (LED) | 0.001 | 2 |" in table and "| BAS | T_l (LED-P's batches) | 0 | 2 |" in table
    assert "LED-P minus BAS (its paired base), over 2 seeds in P30" in table
    assert "Failed: too-many-s0" in table
    paired = report.paired[0]
    p30 = {(r["row"], r["seed"]): float(r["p30"]) for r in done}
    expected = ((p30["LED-P", "0"] - p30["BAS", "0"]) + (p30["LED-P", "1"] - p30["BAS", "1"])) / 2
    assert paired["mean"] == pytest.approx(expected)  # from results.csv alone
    assert "| LED on / off P30 [%] |" in table and 0.0 <= float(led["p30_led_on"]) <= 1.0
    for name in ("table.md", "table.tex", "table.csv", "paired.csv", "table1.png", "table1.pdf", "subsets.png"):
        assert (out / "report" / name).is_file(), name
    with open(out / "report" / "table.csv", encoding="utf-8") as f:
        assert [r["row"] for r in csv.DictReader(f)] == ["DUMMY", "BAS", "LED-P", "UB"]  # the grid's order
    assert main(["report", str(out)]) == 2 and "--force" in capsys.readouterr().err  # never overwritten silently
    assert main(["report", str(out), "--force"]) == 0


def test_a_rerun_into_the_directory_of_another_sweep_is_refused(tiny_dataset, tmp_path, capsys):
    out = tmp_path / "sweep"
    first = tiny_grid(tmp_path, tiny_dataset, "  - {name: DUMMY, strategy: dummy}\n", seeds=1)
    assert main(["sweep", str(first), "--out", str(out), "--mlflow", "off"]) == 0
    other = tiny_grid(tmp_path, tiny_dataset, "  - {name: DUMMY, strategy: dummy}\n", seeds=2)
    assert main(["sweep", str(other), "--out", str(out), "--mlflow", "off"]) == 2
    assert "holds another sweep" in capsys.readouterr().err
    assert json.loads((out / "sweep.json").read_text())["seeds"] == [0]


def test_the_report_says_which_trials_are_missing(tiny_dataset, tmp_path):
    out = tmp_path / "sweep"
    grid = tiny_grid(tmp_path, tiny_dataset, "  - {name: DUMMY, strategy: dummy}\n", seeds=2)
    run_sweep(load_sweep(grid), out, jobs=1)
    results = (out / RESULTS_FILE).read_text().splitlines()
    (out / RESULTS_FILE).write_text("\n".join(results[:2]) + "\n")  # as if stopped after the first trial
    assert build_report(out).missing == ["dummy-s1"]


@pytest.fixture(scope="module")
def local_ray():
    """One local Ray for the module's Ray tests (`run_sweep` and `_run_ray` use a running one and leave it)."""
    import ray
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_the_ray_backend_runs_the_same_trials_as_the_pool(tiny_dataset, tmp_path, local_ray):
    rows = "  - {name: DUMMY, strategy: dummy}\n  - {name: UB, strategy: ub, epochs: 1}\n"
    grid = tiny_grid(tmp_path, tiny_dataset, rows, seeds=2)
    # One thread a trial on both (a pool of 2; Ray's 1 CPU a task): the same seed and thread count train the same
    # run, bit for bit (channels-last training rounds differently on another thread count).
    local = run_sweep(load_sweep(grid), tmp_path / "local", jobs=2)
    on_ray = run_sweep(load_sweep(grid), tmp_path / "ray", backend="ray", jobs=1)  # 1 CPU a task: 2 at once
    assert (local.done, on_ray.done, on_ray.failed) == (4, 4, 0)
    figures = [{r["trial"]: r["p30"] for r in read_results(d)} for d in (tmp_path / "local", tmp_path / "ray")]
    assert figures[0] == figures[1]  # seeded: the same runs, wherever they ran


def test_the_report_is_made_from_results_csv_alone(tmp_path):
    """A hand-written results.csv (no sweep.json, no run directories): P+30, the paired statistics and the
    sensitivity figure come out of it."""
    from cfkit.sweep.runner import COLUMNS, write_results

    p30 = {("BAS-30", 0): 0.50, ("BAS-30", 1): 0.60, ("UB", 0): 0.90, ("UB", 1): 0.90,
           ("LED-P-30 lambda 0.01", 0): 0.55, ("LED-P-30 lambda 0.01", 1): 0.70,
           ("LED-P-30 lambda 0.001", 0): 0.52, ("LED-P-30 lambda 0.001", 1): 0.62}
    strategy = {"BAS-30": "bas", "UB": "ub", "LED-P-30 lambda 0.01": "ledp", "LED-P-30 lambda 0.001": "ledp"}
    rows = []
    for (row, seed), value in p30.items():
        lam = row.rsplit(" ", 1)[1] if strategy[row] == "ledp" else "0.0"
        rows.append({**dict.fromkeys(COLUMNS, ""), "trial": f"{row}-s{seed}", "row": row, "seed": seed,
                     "status": "done", "strategy": strategy[row], "lam": lam, "labeled_fraction": 0.3,
                     "base": "BAS-30" if strategy[row] == "ledp" else "", "p30": value, "rho_u": 0.5,
                     "rho_v": 0.5, "median_error_px": 3.0, "led_auc": 0.6})
    out = tmp_path / "sweep"
    out.mkdir()
    write_results(out, rows)
    report = build_report(out)
    # P+30 from the means: LED-P-30 lambda 0.01 at 0.625, BAS-30 at 0.55, UB at 0.90 -> 21.4 %.
    line = next(x for x in report.markdown.splitlines() if x.startswith("| LED-P-30 lambda 0.01 |"))
    assert line.split(" | ")[1:4] == ["T_l + T_u (LED)", "0.01", "2"] and line.split(" | ")[7] == "21.4"
    paired = {p["row"]: p for p in report.paired}
    assert paired["LED-P-30 lambda 0.01"]["mean"] == pytest.approx(0.075)
    assert paired["LED-P-30 lambda 0.001"]["mean"] == pytest.approx(0.02)
    assert (out / "report" / "sensitivity.png").is_file() and report.missing == []


def test_each_trial_logs_to_tensorboard_and_to_the_sweeps_mlflow_experiment(tiny_dataset, tmp_path):
    from mlflow.tracking import MlflowClient

    from cfkit.learn.tracking import mlflow_store

    grid = tiny_grid(tmp_path, tiny_dataset, "  - {name: UB, strategy: ub, epochs: 1}\n", seeds=2)
    out = tmp_path / "ub-sweep"
    # Two processes at once on a store nobody has opened yet: the sweep makes its tables first.
    result = run_sweep(load_sweep(grid), out, jobs=2, mlflow=str(tmp_path / "mlruns"))
    assert result.done == 2 and any((out / "trials" / "ub-s0" / "tb").iterdir())
    client = MlflowClient(mlflow_store(str(tmp_path / "mlruns"))[0])
    experiment = client.get_experiment_by_name("ub-sweep")
    logged = next(r for r in client.search_runs([experiment.experiment_id]) if r.data.tags["seed"] == "0")
    assert logged.data.tags["row"] == "UB" and logged.data.tags["seed"] == "0" and logged.info.status == "FINISHED"
    p30 = float(next(r for r in read_results(out) if r["trial"] == "ub-s0")["p30"])
    assert [m.value for m in client.get_metric_history(logged.info.run_id, "eval/Q/p30")] == [pytest.approx(p30)]


def test_the_report_checks_the_papers_orderings(tmp_path):
    """Table I's orderings on a hand-written results.csv: each pass or FAIL from the means, n/a without its rows."""
    from cfkit.sweep.runner import COLUMNS, write_results

    figures = {  # row: (strategy, labeled_fraction, P30 of seeds 0 and 1, median error px)
        "DUMMY": ("dummy", "", (0.08, 0.08), 40.0), "BAS-100": ("bas", "", (0.80, 0.84), 8.0),
        "UB": ("ub", "", (0.84, 0.86), 6.0), "AE-P-512": ("aep", "", (0.10, 0.12), 38.0),
        "Frontnet": ("frontnet", "", (0.60, 0.62), 30.0), "EDNN": ("ednn", "", (0.86, 0.88), 9.0),
    }
    rows = [{**dict.fromkeys(COLUMNS, ""), "trial": f"{name}-s{seed}", "row": name, "seed": seed, "status": "done",
             "strategy": strategy, "lam": "0.0", "labeled_fraction": fraction, "p30": p30[seed], "rho_u": 0.5,
             "rho_v": 0.5, "median_error_px": error, "led_auc": 0.5}
            for name, (strategy, fraction, p30, error) in figures.items() for seed in (0, 1)]
    out = tmp_path / "sweep"
    out.mkdir()
    write_results(out, rows)
    verdicts = {c.claim: c.verdict for c in build_report(out).orderings}
    assert verdicts == {
        "AE-P-512 near chance": "pass",  # 11 % against 8 %
        "CLIP near chance (P30 within 10 points of DUMMY's)": "n/a",  # no clip row
        "UB best": "FAIL",  # EDNN's 87 % above UB's 85 %
        "Frontnet's D̃ worse than BAS-100's": "pass",
        "EDNN between DUMMY and BAS-100 in P30": "FAIL",  # 87 % above BAS-100's 82 %
    }


def test_held_out_multiplies_the_rows_by_room_and_old_sweep_files_read_as_the_ordinary_split(tmp_path):
    sweep = load_sweep(grid_file(tmp_path, "recipe: r.yaml\nseeds: 2\nheld_out: [null, office]\n"
                                           "rows: [{name: BAS, strategy: bas}, "
                                           "{name: LED-P, strategy: ledp, lambda: 0.001, base: BAS}]\n"))
    assert sweep.held_out == (None, "office")
    assert [t.id for t in sweep.trials()[:4]] == ["bas-s0", "led-p-s0", "bas-office-s0", "led-p-office-s0"]
    assert len(sweep.trials()) == 8
    assert Sweep.from_dict(json.loads(json.dumps(sweep.to_dict()))) == sweep
    old = {k: v for k, v in sweep.to_dict().items() if k != "held_out"}  # a sweep.json from before held_out
    assert Sweep.from_dict(old).held_out == (None,) and len(Sweep.from_dict(old).trials()) == 4


@pytest.mark.parametrize(("text", "message"), [
    ("dataset: d\nheld_out: [office]\nrows: [{name: A, strategy: ub}]\n", "held_out needs a recipe"),
    ("recipe: r\nheld_out: office\nrows: [{name: A, strategy: ub}]\n", "held_out: must be a non-empty list"),
    ("recipe: r\nheld_out: [office, office]\nrows: [{name: A, strategy: ub}]\n", "each room .* once"),
    ("recipe: r\nheld_out: [null, b]\nrows: [{name: A-b, strategy: ub}, {name: A, strategy: bas}]\n",
     "same trial folder name"),
])
def test_a_bad_held_out_is_one_line(tmp_path, text, message):
    with pytest.raises(InputError, match=message):
        load_sweep(grid_file(tmp_path, text))


def test_a_held_out_sweep_splits_each_room_from_one_set_of_recordings(tmp_path):
    recipe = tmp_path / "tiny.yaml"
    recipe.write_text("name: tiny\ntest_fraction: 0.34\nlabeled: 10\nsize: 32\n"
                      "generate: {sequences: 3, duration_s: 4.0, fps: 5.0, seed: 1, distance_range_m: [0.2, 0.6]}\n",
                      encoding="utf-8")
    grid = grid_file(tmp_path, f"recipe: {recipe}\nheld_out: [null, office]\n"
                               "rows: [{name: DUMMY, strategy: dummy}]\n")
    out = tmp_path / "sweep"
    assert run_sweep(load_sweep(grid), out, jobs=1).done == 2
    office = json.loads((out / "dataset-office" / "manifest.json").read_text())
    assert office["recipe"]["test_environment"] == "office" and office["counts"]["Q"]["sequences"] == [1]
    assert json.loads((out / "dataset" / "manifest.json").read_text())["recipe"]["test_environment"] is None
    results = {r["trial"]: r for r in read_results(out)}
    assert results["dummy-office-s0"]["held_out"] == "office" and results["dummy-s0"]["held_out"] == ""
    for r in results.values():  # DUMMY's constant point decodes alike
        assert r["p30_argmax"] == r["p30_barycenter"] == r["p30"] and r["median_error_px_barycenter"]


def test_the_generalization_table_and_the_decoder_figures_come_from_results_csv_alone(tmp_path):
    """A hand-written results.csv: P30 in room and with each room held out, retention and the paired difference
    per room, the decoders' figures, and an older row without the decoder columns."""
    from cfkit.sweep.runner import COLUMNS, write_results

    p30 = {("BAS-30", "", 0): 0.60, ("BAS-30", "", 1): 0.70, ("LED-P-30", "", 0): 0.62, ("LED-P-30", "", 1): 0.66,
           ("BAS-30", "office", 0): 0.30, ("BAS-30", "office", 1): 0.42,
           ("LED-P-30", "office", 0): 0.31, ("LED-P-30", "office", 1): 0.33,
           ("BAS-30", "warehouse", 0): 0.45, ("BAS-30", "warehouse", 1): 0.35,
           ("LED-P-30", "warehouse", 0): 0.50, ("LED-P-30", "warehouse", 1): 0.44}
    rows = []
    for (row, room, seed), value in p30.items():
        ledp = row.startswith("LED")
        decoders = {"p30_argmax": value, "p30_barycenter": value - 0.1, "median_error_px_argmax": 4.0,
                    "median_error_px_barycenter": 5.0 + seed}
        rows.append({**dict.fromkeys(COLUMNS, ""), "trial": f"{row}-{room}-s{seed}", "row": row, "held_out": room,
                     "seed": seed, "status": "done", "strategy": "ledp" if ledp else "bas",
                     "lam": 0.001 if ledp else 0.0, "labeled_fraction": 0.3, "base": "BAS-30" if ledp else "",
                     "p30": value, "median_error_px": 4.0, **(decoders if room != "warehouse" else {})})
    out = tmp_path / "sweep"
    out.mkdir()
    write_results(out, rows)
    report = build_report(out)
    lines = report.markdown.splitlines()
    assert [r.label for r in report.rows][:3] == ["BAS-30", "LED-P-30", "BAS-30 (office held out)"]
    assert [p["row"] for p in report.paired] == ["LED-P-30"]  # Table I: the ordinary split's rows only
    assert lines[2].startswith("| BAS-30 | T_l (LED-P's batches) | 0 | 2 |") and lines[4] == ""
    table = {(e["held_out"], e["row"]): e for e in report.generalization}
    assert list(table) == [("office", "BAS-30"), ("office", "LED-P-30"), ("warehouse", "BAS-30"),
                           ("warehouse", "LED-P-30")]
    office = table["office", "BAS-30"]
    assert office["p30_mean"] == pytest.approx(0.36) and office["in_room_p30_mean"] == pytest.approx(0.65)
    ratios = [0.30 / 0.60, 0.42 / 0.70]  # seed by seed
    assert office["retention_mean"] == pytest.approx(0.55) and office["retention_pairs"] == 2
    assert office["retention_ci95"] == pytest.approx(12.706 * abs(ratios[0] - ratios[1]) / 2, rel=1e-3)
    assert table["office", "BAS-30"]["paired"] is None
    assert table["office", "LED-P-30"]["paired"]["mean"] == pytest.approx(-0.04)  # (0.01 - 0.09) / 2
    assert table["warehouse", "LED-P-30"]["paired"]["mean"] == pytest.approx(0.07)
    assert "| BAS-30 | office | 2 | 36.0 ± 76.2 | 65.0 ± 63.5 | 55.0 ± 63.5 |" in lines
    assert "| LED-P-30 | office | 2 | 32.0 ± 12.7 | 64.0 ± 25.4 | 50.0 ± 0.0 |" in lines  # 0.31 / 0.62, 0.33 / 0.66
    assert any(x.startswith("- LED-P-30 minus BAS-30 (its paired base) with warehouse held out, over 2 seeds in "
                            "P30: +7.0 points") for x in lines)
    # The decoders: each row's argmax and barycenter figures; the rows without the columns skipped, said so.
    assert "| BAS-30 (office held out) | 36.0 ± 76.2 | 26.0 ± 76.2 | 4.0 ± 0.0 | 5.5 ± 6.4 |" in lines
    assert any(x.startswith("- Decoders: 2 row(s) without the decoder columns") and "LED-P-30 (warehouse held out)"
               in x for x in lines)
    with open(out / "report" / "generalization.csv", encoding="utf-8") as f:
        written = list(csv.DictReader(f))
    assert float(written[1]["minus_base_mean"]) == pytest.approx(-0.04) and written[0]["minus_base_mean"] == ""
    for name in ("decoders.png", "decoders.pdf", "table1.png"):
        assert (out / "report" / name).is_file(), name


def test_an_ednn_row_pre_trains_on_the_synthetic_set_the_sweep_renders(tiny_dataset, tmp_path):
    grid = grid_file(tmp_path, f"dataset: {tiny_dataset}\nseeds: 1\n"
                               "synthetic: {count: 12, distance_range: [0.2, 0.6]}\n"
                               "train: {epochs: 1, batch: 32, labeled: 40}\nrows: [{name: EDNN, strategy: ednn, "
                               "pretext_epochs: 1}]\n")
    out = tmp_path / "ednn-sweep"
    assert run_sweep(load_sweep(grid), out, jobs=1).done == 1
    manifest = json.loads((out / "synthetic" / "manifest.json").read_text())
    assert manifest["synthetic"] and manifest["frames"] == 12 and manifest["image_size"] == [96, 96]
    config = json.loads((out / "trials" / "ednn-s0" / "config.json").read_text())
    assert config["train"]["synthetic"] == str(out / "synthetic")
    assert json.loads((out / "trials" / "ednn-s0" / "metrics.jsonl").read_text().splitlines()[0])["samples"] == 12


def test_a_trial_whose_ray_worker_dies_is_retried_then_recorded_not_lost(tmp_path, local_ray):
    """A real Ray worker killed (os._exit) on every try: the task runs again, then its row says so; the other
    trial of the sweep is done."""
    from cfkit.sweep.runner import TrialSpec, _run_ray, trial_row

    attempts = tmp_path / "attempts"
    attempts.mkdir()

    def dies_or_runs(spec):
        import os
        import uuid

        (attempts / f"{spec.trial}-{uuid.uuid4().hex}").touch()
        if spec.trial == "dies-s0":
            os._exit(1)  # the worker process is gone, as after a kill -9 or the OOM killer
        return trial_row(spec)

    specs = [TrialSpec(name, name.split("-")[0], None, None, 0, {"strategy": "ub"}, "-", str(tmp_path / name), 0,
                       None, "sweep") for name in ("dies-s0", "runs-s0")]
    rows = []
    _run_ray(specs, 1, None, lambda count: None, rows.append, trial=dies_or_runs, retries=1)
    by_trial = {r["trial"]: r for r in rows}
    assert by_trial["runs-s0"]["status"] == "done"
    assert by_trial["dies-s0"]["status"] == "failed" and "Ray worker died 2 times" in by_trial["dies-s0"]["error"]
    assert len(list(attempts.glob("dies-s0-*"))) == 2  # tried, then tried again


def test_a_pool_worker_stops_when_the_sweep_process_dies(tmp_path):
    """The sweep's process killed outright (no cleanup of its pool) while its worker runs a trial: the worker
    interrupts itself, as Ctrl-C would, instead of training on for nobody."""
    import os
    import subprocess
    import sys
    import textwrap

    import psutil

    script = tmp_path / "sweep.py"
    script.write_text(textwrap.dedent('''
        import multiprocessing, os, signal, sys
        from cfkit.sweep.runner import _start_worker

        def trial(started):
            with open(started, "w") as fifo:
                fifo.write(str(os.getpid()))
            signal.pause()  # busy in its trial until a signal

        if __name__ == "__main__":
            started, worker = sys.argv[1:]
            pool = multiprocessing.get_context("spawn").Pool(1, initializer=_start_worker, initargs=(1, os.getpid()))
            pool.apply_async(trial, (started,))
            with open(started) as fifo:  # returns once the worker is in its trial
                pid = fifo.read()
            with open(worker, "w") as f:
                f.write(pid)
            os._exit(0)
    '''))
    os.mkfifo(tmp_path / "started")
    subprocess.run([sys.executable, str(script), str(tmp_path / "started"), str(tmp_path / "worker")], timeout=120,
                   check=True)
    worker = psutil.Process(int((tmp_path / "worker").read_text()))
    try:
        worker.wait(timeout=60)
    except psutil.TimeoutExpired:
        assert worker.status() == psutil.STATUS_ZOMBIE  # gone, but not reaped by this container's init

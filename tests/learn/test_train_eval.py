import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from cfkit.cli import main
from cfkit.dataset.format import open_dataset, read_targets
from cfkit.errors import ConfigError, InputError, Interrupted, OutputExists
from cfkit.files import exclusive_lock
from cfkit.learn import runtime
from cfkit.learn.config import TrainConfig
from cfkit.learn.evaluate import DECODER_FIGURES, evaluate, metrics_of
from cfkit.learn.run import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    EVAL_FILE,
    METRICS_FILE,
    PREDICTIONS_FILE,
    WEIGHTS_FILE,
    eval_multi_file,
)
from cfkit.learn.runtime import native_bf16, resolve_precision, torch_threads
from cfkit.learn.train import train


def config(dataset, out, **kw):
    return TrainConfig(dataset=str(dataset), out=str(out), **{"epochs": 2, "seed": 0, **kw})


@pytest.fixture(scope="module")
def trained(tiny_dataset, tmp_path_factory):
    # One thread, whatever ran before: the layout (channels-last on one thread) and so the trained weights depend
    # on the thread count, and the suite's order used to decide it.
    with torch_threads(1):
        root = tmp_path_factory.mktemp("runs")
        bas_tl = train(config(tiny_dataset, root / "bas-tl", strategy="bas-tl", epochs=60))
        dummy = train(config(tiny_dataset, root / "dummy", strategy="dummy"))
    return {"bas_tl": bas_tl, "dummy": dummy, "root": root}


def test_tiny_training_beats_dummy_three_times_over(trained, tiny_dataset):
    bas = evaluate(trained["bas_tl"], tiny_dataset)
    dummy = evaluate(trained["dummy"], tiny_dataset)
    assert bas["count"] == dummy["count"] > 50
    # 120 labels, 120 steps: 0.29-0.46 over seeds and thread counts (DUMMY 0.06); a run that learned nothing
    # stays near DUMMY
    assert bas["p30"] >= 3 * dummy["p30"] and bas["p30"] > 0.2, (bas["p30"], dummy["p30"])


def test_run_directory_contract(trained):
    run = trained["bas_tl"]
    config_json = json.loads((run / CONFIG_FILE).read_text())
    assert config_json["variant"] == "reference" and config_json["image_size"] == [96, 96]
    assert len(config_json["dataset_manifest_sha256"]) == 64 and config_json["train"]["epochs"] == 60
    assert config_json["strategy"] == "bas-tl" and config_json["strategies_version"] == 2
    assert "T_l" in config_json["strategy_meaning"] and config_json["train"]["mode"] == "cfkit"
    # `auto` is recorded as what it resolved to on this machine
    assert config_json["train"]["precision"] == "auto"
    assert config_json["precision"] == ("bf16" if native_bf16(torch.device("cpu")) else "fp32")
    state = torch.load(run / WEIGHTS_FILE, weights_only=True)
    assert "layers.0.weight" in state
    lines = [json.loads(line) for line in (run / METRICS_FILE).read_text().splitlines()]
    assert [m["epoch"] for m in lines] == list(range(1, 61))
    assert {"loss", "loss_task", "loss_pretext", "lr", "samples_per_s"} <= set(lines[0])
    assert lines[-1]["loss_task"] < lines[0]["loss_task"]


@pytest.mark.parametrize("native", [True, False])
def test_precision_auto_is_bf16_only_where_the_hardware_computes_it(native, monkeypatch, caplog):
    monkeypatch.setattr(runtime, "native_bf16", lambda device: native)
    cpu = torch.device("cpu")
    assert resolve_precision("auto", cpu) == ("bf16" if native else "fp32")
    assert resolve_precision("fp32", cpu) == "fp32"
    with caplog.at_level("WARNING", logger="cfkit.learn.runtime"):
        assert resolve_precision("bf16", cpu) == "bf16"  # asked for explicitly: kept, but an emulated one is flagged
    assert ("emulated" in caplog.text) is not native


def test_fp32_channels_last_training_computes_what_the_plain_layout_does(tiny_dataset, tmp_path):
    from cfkit.learn.model import LedPretextFCN

    torch.manual_seed(0)
    images, targets = torch.rand(8, 1, 64, 64), torch.rand(8, 2, 8, 8)
    plain = LedPretextFCN().train()
    packed = LedPretextFCN().train().to(memory_format=torch.channels_last)
    packed.load_state_dict(plain.state_dict())
    for model, x in ((plain, images), (packed, images.contiguous(memory_format=torch.channels_last))):
        ((model(x).sigmoid() - targets) ** 2).mean().backward()
    for (name, a), b in zip(plain.named_parameters(), packed.parameters(), strict=True):
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-4, atol=1e-7, msg=name)
    with torch_threads():
        torch.set_num_threads(2)
        # On AVX2 channels-last batch norm stops scaling over threads; on AVX512 channels-last still wins.
        assert not runtime.channels_last("fp32", torch.device("cpu"), capability="AVX2")
        assert runtime.channels_last("fp32", torch.device("cpu"), capability="AVX512")
        torch.set_num_threads(1)
        assert runtime.channels_last("fp32", torch.device("cpu"), capability="AVX2")
        assert not runtime.channels_last("bf16", torch.device("cpu"))
        # A run trained channels-last saves plain tensors that load into a fresh model.
        run = train(config(tiny_dataset, tmp_path / "fp32", strategy="bas-tl", epochs=1, precision="fp32"))
    state = torch.load(run / WEIGHTS_FILE, weights_only=True)
    assert all(t.is_contiguous() for t in state.values())
    LedPretextFCN().load_state_dict(state)


def test_eval_figures_equal_those_recomputed_from_predictions(trained, tiny_dataset):
    result = evaluate(trained["bas_tl"], tiny_dataset)
    with np.load(trained["bas_tl"] / PREDICTIONS_FILE) as p:
        predictions = {k: p[k] for k in p.files}
    assert set(predictions) >= {"u", "v", "u_hat", "v_hat", "led", "led_prob", "sequence", "index"}
    again = metrics_of(predictions, 96, json.loads((tiny_dataset / "manifest.json").read_text())["exposures"])
    for key in ("rho_u", "rho_v", "p30", "median_error_px", "led_auc", "count"):
        assert again[key] == pytest.approx(result[key], nan_ok=True)
    by_hand = np.mean(np.hypot(predictions["u_hat"] - predictions["u"], predictions["v_hat"] - predictions["v"])[
        predictions["visible"]] < 30 * 96 / 320)
    assert result["p30"] == pytest.approx(by_hand)
    assert set(result["subsets"]) >= {"led_on", "led_off"}
    assert json.loads((trained["bas_tl"] / EVAL_FILE).read_text())["p30"] == result["p30"]


def test_eval_json_carries_both_decoders_figures_and_the_chosen_ones_at_the_top(trained, tiny_dataset):
    run = trained["bas_tl"]
    barycenter = evaluate(run, tiny_dataset, decode="barycenter")
    with np.load(run / PREDICTIONS_FILE) as p:  # what the top level and predictions.npz hold: the chosen decoder
        recomputed = metrics_of({k: p[k] for k in p.files}, 96, [])
    argmax = evaluate(run, tiny_dataset)
    assert set(argmax["decoders"]) == {"argmax", "barycenter"} and argmax["decoders"] == barycenter["decoders"]
    for result, decoder in ((argmax, "argmax"), (barycenter, "barycenter")):
        figures = result["decoders"][decoder]
        assert set(figures) == set(DECODER_FIGURES) and all(figures[k] == result[k] for k in DECODER_FIGURES)
    assert barycenter["decoders"]["barycenter"]["p30"] == pytest.approx(recomputed["p30"])
    assert argmax["decoders"]["barycenter"]["median_error_px"] != argmax["median_error_px"]  # decoded apart
    assert json.loads((run / EVAL_FILE).read_text())["decoders"] == argmax["decoders"]
    dummy = evaluate(trained["dummy"], tiny_dataset)  # a constant point: both decoders give its figures
    assert json.dumps(dummy["decoders"]["argmax"]) == json.dumps(dummy["decoders"]["barycenter"])


def test_resume_continues_from_the_checkpoint(tiny_dataset, tmp_path):
    full = train(config(tiny_dataset, tmp_path / "full", strategy="ledp", epochs=4))
    partial = config(tiny_dataset, tmp_path / "partial", strategy="ledp", epochs=4)
    calls = []

    def stop_in_epoch_three(batch, per_epoch, figures):
        calls.append(figures["epoch"])
        if figures["epoch"] == 3:
            raise KeyboardInterrupt

    with pytest.raises(Interrupted, match="--resume"):
        train(partial, on_batch=stop_in_epoch_three)
    assert len((tmp_path / "partial" / METRICS_FILE).read_text().splitlines()) == 2
    train(partial, resume=True)
    a = torch.load(full / WEIGHTS_FILE, weights_only=True)
    b = torch.load(tmp_path / "partial" / WEIGHTS_FILE, weights_only=True)
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-5)  # the same run as without the stop
    epochs = [json.loads(x)["epoch"] for x in (tmp_path / "partial" / METRICS_FILE).read_text().splitlines()]
    assert epochs == [1, 2, 3, 4]


def test_a_stop_while_the_checkpoint_is_written_keeps_the_previous_epoch(tiny_dataset, tmp_path, monkeypatch):
    partial = config(tiny_dataset, tmp_path / "partial", strategy="bas-tl", epochs=3)
    real_save = torch.save
    saves = []

    def stop_in_the_second_save(obj, path):
        saves.append(path)
        if len(saves) == 2:
            Path(path).write_bytes(b"half a checkpoint")
            raise KeyboardInterrupt
        real_save(obj, path)

    monkeypatch.setattr(torch, "save", stop_in_the_second_save)
    with pytest.raises(Interrupted, match="epochs 1-1 are saved"):
        train(partial)
    monkeypatch.setattr(torch, "save", real_save)
    run = tmp_path / "partial"
    assert sorted(p.name for p in run.glob("*.tmp")) == []
    assert torch.load(run / CHECKPOINT_FILE, weights_only=True)["epoch"] == 0
    train(partial, resume=True)
    epochs = [json.loads(x)["epoch"] for x in (run / METRICS_FILE).read_text().splitlines()]
    assert epochs == [1, 2, 3]


def test_resume_keeps_the_precision_the_run_began_in(tiny_dataset, tmp_path, monkeypatch, caplog):
    # Begun where `auto` is bf16 (AMX), resumed where it would be fp32: the run goes on in bf16, flagged as emulated.
    monkeypatch.setattr(runtime, "native_bf16", lambda device: True)
    partial = config(tiny_dataset, tmp_path / "partial", strategy="bas-tl", epochs=2, precision="auto")

    def stop_in_epoch_two(batch, per_epoch, figures):
        if figures["epoch"] == 2:
            raise KeyboardInterrupt

    with pytest.raises(Interrupted):
        train(partial, on_batch=stop_in_epoch_two)
    assert json.loads((tmp_path / "partial" / CONFIG_FILE).read_text())["precision"] == "bf16"
    monkeypatch.setattr(runtime, "native_bf16", lambda device: False)
    assert resolve_precision("auto", torch.device("cpu")) == "fp32"
    with caplog.at_level("WARNING", logger="cfkit.learn.runtime"):
        train(partial, resume=True)
    assert "emulated" in caplog.text
    assert len((tmp_path / "partial" / METRICS_FILE).read_text().splitlines()) == 2


def test_bad_inputs(tiny_dataset, tmp_path, trained):
    with pytest.raises(OutputExists):
        train(config(tiny_dataset, trained["bas_tl"], strategy="bas-tl"))
    broken = tmp_path / "broken"
    shutil.copytree(tiny_dataset, broken)
    (broken / "labels.npz").unlink()
    with pytest.raises(InputError, match=r"labels\.npz is missing"):
        train(config(broken, tmp_path / "r1"))
    old = tmp_path / "old"
    shutil.copytree(tiny_dataset, old)
    manifest = json.loads((old / "manifest.json").read_text())
    manifest["format_version"] = 0
    (old / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(InputError, match="format version 0"):
        train(config(old, tmp_path / "r2"))
    no_tl = tmp_path / "no-tl"
    shutil.copytree(tiny_dataset, no_tl)
    with np.load(no_tl / "labels.npz") as z:
        labels = {k: z[k] for k in z.files}
    labels["split"] = np.where(labels["split"] == 0, 1, labels["split"]).astype(np.uint8)
    np.savez(no_tl / "labels.npz", **labels)
    with pytest.raises(InputError, match="no T_l"):
        train(config(no_tl, tmp_path / "r3"))
    corrupt = tmp_path / "corrupt"
    shutil.copytree(trained["bas_tl"], corrupt)
    (corrupt / WEIGHTS_FILE).write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="corrupt or incompatible weights"):
        evaluate(corrupt, tiny_dataset)
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="no CUDA GPU"):
            train(config(tiny_dataset, tmp_path / "r4", device="cuda"))
    with pytest.raises(ConfigError, match="unknown strategy"):
        config(tiny_dataset, tmp_path / "r5", strategy="magic")
    with pytest.raises(ConfigError, match="applies to ledp only"):
        config(tiny_dataset, tmp_path / "r6", strategy="bas", lam=0.1)


def test_image_size_the_model_cannot_take_and_mismatched_eval(tiny_dataset, tmp_path, trained):
    odd = tmp_path / "odd"
    shutil.copytree(tiny_dataset, odd)
    images = np.load(odd / "images.npy")
    np.save(odd / "images.npy", np.ascontiguousarray(images[:, :, :90]))
    with pytest.raises(InputError, match="multiples of 8"):
        train(config(odd, tmp_path / "r"))
    with pytest.raises(InputError, match="trained on 96x96"):
        evaluate(trained["bas_tl"], odd)


def run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_cli_train_dry_run_eval_and_errors(capsys, tiny_dataset, tmp_path, trained):
    code, out, _ = run(capsys, "train", tiny_dataset, "--strategy", "ledp", "--labeled-fraction", "0.3", "--dry-run")
    assert code == 0 and "21,802 parameters" in out and "M MACs" in out and "36 position-labelled" in out
    assert f"on cpu in {resolve_precision('auto', torch.device('cpu'))} (auto" in out
    code, out, _ = run(capsys, "train", tiny_dataset, "--strategy", "bas", "--epochs", "1", "--out", tmp_path / "cli")
    assert code == 0 and (tmp_path / "cli" / WEIGHTS_FILE).is_file()
    code, out, _ = run(capsys, "eval", trained["bas_tl"], tiny_dataset)
    assert code == 0 and "P30" in out and "led_on" in out
    for args, message in [
        (["train", tiny_dataset, "--device", "cuda", "--out", tmp_path / "x"], "no CUDA GPU"),
        (["train", tmp_path / "missing", "--out", tmp_path / "y"], "not a dataset directory"),
        (["eval", tmp_path / "missing", tiny_dataset], "not a run directory"),
        (["train", tiny_dataset, "--precision", "fp8", "--out", tmp_path / "z"], "--precision"),
    ]:
        if "cuda" in args and torch.cuda.is_available():
            continue
        code, _, err = run(capsys, *args)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (args, err)


def test_a_run_that_has_not_begun_to_localise_is_flagged(trained, tiny_dataset, tmp_path, caplog):
    from cfkit.learn.train import run_stalled, stalled
    from cfkit.pipeline import DEMO_RUNS, summary_lines_of

    # With a vanishing learning rate the loss stays where it started: warned once, at the first drop (epoch 2 of 8).
    frozen = config(tiny_dataset, tmp_path / "frozen", strategy="bas-tl", epochs=8, lr=1e-9)
    with caplog.at_level("WARNING", logger="cfkit.learn.train"):
        train(frozen)
    stuck = [r.getMessage() for r in caplog.records if "has not begun to localise" in r.getMessage()]
    assert len(stuck) == 1 and stuck[0].startswith("epoch 2:")
    lines = [json.loads(line) for line in (tmp_path / "frozen" / METRICS_FILE).read_text().splitlines()]
    assert stalled(lines, frozen) is True and stalled(lines[:1], frozen) is None
    # The same read from run directories: the frozen run, a copy whose loss fell 10 % by the drop, none.
    evaluate(tmp_path / "frozen", tiny_dataset)
    moving = shutil.copytree(tmp_path / "frozen", tmp_path / "moving")
    (moving / METRICS_FILE).write_text("".join(json.dumps({**line, "loss_task": line["loss_task"] * 0.9 ** e}) + "\n"
                                                  for e, line in enumerate(lines)))
    assert run_stalled(tmp_path / "frozen") is True and run_stalled(moving) is False
    assert run_stalled(tmp_path / "missing") is None
    # The demo's summary marks the stalled run, and only it.
    runs = tmp_path / "runs"
    for strategy, _, _ in DEMO_RUNS:
        shutil.copytree(tmp_path / "frozen" if strategy == "ledp" else moving, runs / strategy)
    mark = "(plateau: see its warning above)"
    marked = [line.split()[0] for line in summary_lines_of(runs) if line.endswith(mark)]
    assert marked == ["ledp"]
    # A task loss 10 % below epoch 1's at the first drop (epoch 15 of 60): the run has begun to localise; 4 %: not.
    sixty = config(tiny_dataset, "unused", strategy="bas-tl", epochs=60)
    for fallen, flagged in ((0.10, False), (0.04, True)):
        lines = [{"loss_task": 2e-3 * (1 - fallen * min(e, 14) / 14)} for e in range(60)]
        assert stalled(lines, sixty) is flagged
    # Two epochs drop after the first: nothing to compare epoch 1 with (a benchmark's short runs), not flagged.
    assert stalled([{"loss_task": 2e-3}] * 2, config(tiny_dataset, "unused", strategy="bas-tl", epochs=2)) is None


def test_compiled_forward_matches_the_eager_model_on_full_batches_only():
    from cfkit.learn.model import LedPretextFCN
    from cfkit.learn.runtime import CompiledForward

    torch.manual_seed(0)
    model = LedPretextFCN().eval()  # eval: batch norm uses its running statistics, so both calls see the same ones
    forward = CompiledForward(model, batch=4)
    images = torch.rand(4, 1, 32, 32)
    compiled = forward(images)
    assert forward.proven and forward.compiled is not None
    torch.testing.assert_close(compiled, model(images), rtol=1e-4, atol=1e-4)
    model.train()
    images.requires_grad_(True)
    for call in (forward, model):
        (call(images) ** 2).mean().backward()
        if call is forward:
            compiled_grads = [p.grad.clone() for p in model.parameters()]
            model.zero_grad()
    for a, p in zip(compiled_grads, model.parameters(), strict=True):
        torch.testing.assert_close(a, p.grad, rtol=1e-3, atol=1e-5)
    # A smaller batch (an epoch's last) runs eagerly instead of compiling a second, dynamic-shape graph.
    calls = []
    forward.compiled = lambda x: calls.append(x) or model(x)
    forward(torch.rand(3, 1, 32, 32))
    forward(torch.rand(4, 1, 32, 32))
    assert [len(x) for x in calls] == [4]


def test_a_failing_compiler_falls_back_to_eager_training(tiny_dataset, tmp_path, monkeypatch, caplog):
    eager = train(config(tiny_dataset, tmp_path / "eager", strategy="bas-tl", epochs=2))

    def no_compiler(model, **_):
        def call(images):
            raise RuntimeError("InductorError: C++ compiler not found\nlong trace")
        return call

    monkeypatch.setattr(torch, "compile", no_compiler)
    with caplog.at_level("WARNING", logger="cfkit.learn.runtime"):
        fallback = train(config(tiny_dataset, tmp_path / "fallback", strategy="bas-tl", epochs=2, compile=True))
    warned = [r.getMessage() for r in caplog.records if "torch.compile failed" in r.getMessage()]
    assert warned == ["torch.compile failed (RuntimeError: InductorError: C++ compiler not found); training in "
                      "eager mode"]
    a, b = (torch.load(run / WEIGHTS_FILE, weights_only=True) for run in (eager, fallback))
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=0, atol=0)
    assert json.loads((fallback / CONFIG_FILE).read_text())["train"]["compile"] is True
    # How a run executes is not what it computes: it may resume with or without --compile, not with other epochs.
    train(config(tiny_dataset, tmp_path / "fallback", strategy="bas-tl", epochs=2, compile=False), resume=True)
    with pytest.raises(ConfigError, match=r"--resume with other options .*\(epochs 2 there, 3 here\)"):
        train(config(tiny_dataset, tmp_path / "fallback", strategy="bas-tl", epochs=3), resume=True)


def test_a_corrupt_run_or_dataset_file_is_one_line_and_exit_2(capsys, tiny_dataset, tmp_path, trained):
    listed = tmp_path / "listed"  # a manifest that is a JSON list, not an object
    shutil.copytree(tiny_dataset, listed)
    (listed / "manifest.json").write_text("[]")
    run_copy = tmp_path / "run"
    shutil.copytree(trained["bas_tl"], run_copy)
    (run_copy / CHECKPOINT_FILE).write_bytes(bytes(range(256)) * 4)  # not a pickle: UnpicklingError before
    malformed = tmp_path / "malformed"
    shutil.copytree(trained["bas_tl"], malformed)
    config_json = json.loads((malformed / CONFIG_FILE).read_text())
    (malformed / CONFIG_FILE).write_text(json.dumps({**config_json, "image_size": 96}))
    resume = ["--strategy", "bas-tl", "--epochs", "60", "--resume"]
    for args, message in [
        (["info", listed], "manifest.json: corrupt manifest: a JSON object expected, not a list"),
        (["split", "--summary", listed], "corrupt manifest"),
        (["train", listed, "--strategy", "dummy", "--out", tmp_path / "r"], "corrupt manifest"),
        (["eval", trained["dummy"], listed], "corrupt manifest"),
        (["eval", malformed, tiny_dataset], "unreadable run config ('image_size' is not list: 96)"),
        (["train", tiny_dataset, *resume, "--out", run_copy], "checkpoint.pt: corrupt checkpoint (UnpicklingError)"),
    ]:
        code, _, err = run(capsys, *args)
        assert code == 2 and message in err and len(err.strip().splitlines()) == 1, (args, err)
    assert not (tmp_path / "r").exists()


def test_resume_continues_a_run_directory_that_was_moved(tiny_dataset, tmp_path):
    def stop_in_epoch_two(batch, per_epoch, figures):
        if figures["epoch"] == 2:
            raise KeyboardInterrupt

    with pytest.raises(Interrupted):
        train(config(tiny_dataset, tmp_path / "here", strategy="bas-tl"), on_batch=stop_in_epoch_two)
    moved = (tmp_path / "here").rename(tmp_path / "there")
    train(config(tiny_dataset, moved, strategy="bas-tl"), resume=True)  # config.json still says `out: .../here`
    assert [json.loads(x)["epoch"] for x in (moved / METRICS_FILE).read_text().splitlines()] == [1, 2]
    assert (moved / WEIGHTS_FILE).is_file() and not (tmp_path / "here").exists()


def test_a_second_training_into_the_same_run_directory_fails_at_once(capsys, tiny_dataset, tmp_path):
    out = tmp_path / "run"
    with exclusive_lock(out):  # as a first `cfkit train --out run` holds it, in this or another process
        code, _, err = run(capsys, "train", tiny_dataset, "--strategy", "dummy", "--out", out)
        assert not out.exists()
        code_resume, _, err_resume = run(capsys, "train", tiny_dataset, "--strategy", "dummy", "--out", out,
                                         "--resume")
    assert code == code_resume == 2
    for message in (err, err_resume):
        assert len(message.strip().splitlines()) == 1 and f"{out}: another process (pid " in message, message
    assert run(capsys, "train", tiny_dataset, "--strategy", "dummy", "--out", out)[0] == 0  # free again
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run"]  # the lock file went with its lock


@pytest.fixture(scope="module")
def two_drone_set(tmp_path_factory):
    """A multi-drone test set in the room and at the distances the tiny dataset's runs were trained on."""
    out = tmp_path_factory.mktemp("multi") / "multi"
    assert main(["sim", "multi", "--out", str(out), "--count", "24", "--targets", "2", "--env", "office",
                 "--distance-range", "0.3,0.6", "--seed", "1"]) == 0
    return out


def test_multi_drone_evaluation_of_a_trained_run(trained, two_drone_set, capsys):
    code, out, _ = run(capsys, "eval", trained["bas_tl"], two_drone_set, "--decode", "multi")
    figures = json.loads((trained["bas_tl"] / eval_multi_file()).read_text())
    assert code == 0 and "precision" in out and f"{figures['targets']} targets in view in 24 frames" in out
    visible = read_targets(open_dataset(two_drone_set))["visible"]
    assert figures["targets"] == visible.sum() and figures["frames"] == 24 and figures["threshold_px"] == 9.0
    assert figures["true_positives"] + figures["false_positives"] == figures["detections"] > 0
    assert figures["true_positives"] + figures["false_negatives"] == figures["targets"]
    for name in ("precision", "recall", "f1"):
        assert 0.0 <= figures[name] <= 1.0, (name, figures)
    assert figures["recall"] == figures["true_positives"] / figures["targets"]
    assert figures["split"] == "Q" and figures["decode"] == "multi"


def test_multi_drone_evaluation_of_dummy_is_its_one_guess_per_frame(trained, two_drone_set):
    figures = evaluate(trained["dummy"], two_drone_set, decode="multi")
    assert figures["detections"] == 24 and figures["targets"] == 48  # every target in view
    assert figures["precision"] == figures["true_positives"] / 24 <= 0.5
    assert figures["recall"] == figures["true_positives"] / 48


def test_a_synthetic_set_trains_and_has_no_targets_to_evaluate_on(capsys, tmp_path):
    code, out, _ = run(capsys, "sim", "synthetic", "--out", tmp_path / "ts", "--count", "16", "--size", "32")
    assert code == 0 and "T_l      16 frames (16 with the target in view)" in out
    assert "LED gauges on T_l (16 frames)" in out  # a set without Q: its T_l's
    code, _, _ = run(capsys, "train", tmp_path / "ts", "--strategy", "bas-tl", "--epochs", "1", "--out",
                     tmp_path / "run", "--mlflow", "off")
    assert code == 0 and (tmp_path / "run" / WEIGHTS_FILE).is_file()
    code, _, err = run(capsys, "eval", tmp_path / "run", tmp_path / "ts", "--split", "T_l", "--decode", "multi")
    assert code == 2 and "has no targets.npz: not a multi-drone set" in err and len(err.strip().splitlines()) == 1
    code, _, err = run(capsys, "sim", "synthetic", "--out", tmp_path / "ts", "--count", "16")
    assert code == 2 and "already exists" in err

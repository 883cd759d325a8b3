"""Does the LED pretext on its own teach a network where the drone is? A check for a dataset.

LED-P can only beat BAS through the pretext if predicting the LED state, learned from `T_u`'s free labels,
builds features that also localise the drone. This probe measures that without any position label in the
backbone's training:

1. pretext: the network trained on `L_pretext` alone (lambda = 1) over `T_l u T_u` for `--epochs` epochs, with
   the paper's optimiser, schedule and augmentation; the pretext loss is printed as it goes (ln 2 = 0.693 is
   chance) with the LED AUC it reaches on `T_u` and on `Q`;
2. linear probe: everything frozen but the last 1x1 convolution, which is trained on LED-P-30's labelled
   frames with `L_task` (40 epochs over them alone, the `bas-tl` regime) and evaluated on `Q` (P30);
3. the same probe on the untrained network (its batch-norm statistics gathered from the same frames), and on
   a backbone trained with the labels themselves (`bas-tl` on those 300 frames, 40 epochs), which shows what
   the probe reads out of features that do localise. Each probe starts from a fresh position channel of the last layer.

If the pretext is learned and its features localise, (2) beats (3)'s untrained network by far. Run:
`python benchmarks/pretext_probe.py DATASET [--epochs 20] [--seed 0]` (about 2 min at 96x96 on a 2-core CPU).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from cfkit.dataset.format import open_dataset
from cfkit.errors import CfkitError
from cfkit.learn.augment import BatchAugmenter
from cfkit.learn.config import TrainConfig, learning_rate
from cfkit.learn.evaluate import metrics_of, model_predictions, split_rows
from cfkit.learn.losses import losses, target_maps
from cfkit.learn.model import LedPretextFCN
from cfkit.learn.runtime import resolve_precision
from cfkit.learn.train import position_prior
from cfkit.learn.training_data import TrainingData, training_data


def fit(model: LedPretextFCN, data: TrainingData, params: list[torch.nn.Parameter], epochs: int, lam: float,
        rows: torch.Tensor, size: tuple[int, int], seed: int) -> list[float]:
    """`epochs` of the paper's training of `params` on `rows` of `data`; returns each epoch's mean pretext loss."""
    height, width = size
    schedule = TrainConfig(dataset="-", out="-", strategy="bas", epochs=epochs)
    optimizer = torch.optim.Adam(params, lr=schedule.lr)
    augmenter = BatchAugmenter(height, width, seed=seed)
    order_source = torch.Generator().manual_seed(seed + 7)
    labelled_share = float(data.labelled[rows].float().mean())
    known_share = float((data.led[rows] >= 0).float().mean())
    bf16 = resolve_precision("auto", torch.device("cpu")) == "bf16"
    pretext = []
    for epoch in range(epochs):
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(schedule, epoch)
        total = 0.0
        for index in rows[torch.randperm(len(rows), generator=order_source)].split(schedule.batch):
            images, u, v = augmenter(data.images[index].float().div_(255.0)[:, None], data.u[index], data.v[index])
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                logits = model(images)
            terms = losses(logits, target_maps(u, v, height, width), data.labelled[index], data.led[index], lam,
                           task_count=len(index) * labelled_share, pretext_count=len(index) * known_share)
            optimizer.zero_grad(set_to_none=True)
            terms.total.backward()
            optimizer.step()
            total += terms.pretext * len(index)
        pretext.append(total / len(rows))
    return pretext


def probe(dataset: Path, backbone_epochs: int, seed: int) -> None:
    ds = open_dataset(dataset)
    size = ds.image_size
    exposures = ds.manifest.get("exposures", [])
    data = training_data(ds, TrainConfig(dataset=str(dataset), out="-", strategy="ledp", labeled_fraction=0.3,
                                         seed=seed))
    every = torch.arange(len(data.images))
    labelled = every[data.labelled]
    for name in ("pretext", "untrained", "labels"):
        started = time.perf_counter()
        torch.manual_seed(seed)
        model = LedPretextFCN()
        model.init_position_prior(position_prior(*size))
        model.train()
        if name == "pretext":
            curve = fit(model, data, list(model.parameters()), backbone_epochs, 1.0, every, size, seed)
            print("pretext loss by epoch (chance 0.693): " + ", ".join(f"{x:.3f}" for x in curve), flush=True)
        elif name == "untrained":
            with torch.no_grad():  # batch-norm running statistics of the untrained network
                for index in every.split(64):
                    model(data.images[index].float().div_(255.0)[:, None])
        else:
            fit(model, data, list(model.parameters()), 40, 0.0, labelled, size, seed)
        model.eval()  # frozen backbone: batch norm uses its running statistics
        head = model.layers[-1]
        with torch.no_grad():  # a fresh position channel; the LED channel stays as trained
            head.weight[0] = torch.nn.Conv2d(head.in_channels, 1, 1).weight[0]
        model.init_position_prior(position_prior(*size))
        for p in model.parameters():
            p.requires_grad_(p is head.weight or p is head.bias)
        fit(model, data, list(head.parameters()), 40, 0.0, labelled, size, seed)
        on_u, on_q = (metrics_of(model_predictions(model, ds, split_rows(ds, split)), size[1], exposures)
                      for split in ("T_u", "test"))
        subsets = on_q["subsets"]
        print(f"{name:9s} backbone + linear probe: P30 on Q {on_q['p30']:.1%} (LED on {subsets['led_on']['p30']:.1%}, "
              f"off {subsets['led_off']['p30']:.1%}); LED AUC T_u {on_u['led_auc']:.1%}, Q {on_q['led_auc']:.1%} "
              f"({time.perf_counter() - started:.0f} s)", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("dataset", type=Path, help="dataset directory (from cfkit split)")
    parser.add_argument("--epochs", type=int, default=20, help="epochs of pretext training of the backbone")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    try:
        probe(args.dataset, args.epochs, args.seed)
    except CfkitError as exc:
        raise SystemExit(f"pretext_probe: {exc}") from None


if __name__ == "__main__":
    main()

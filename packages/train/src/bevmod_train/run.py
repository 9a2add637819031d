"""`train`: one training run from a labels MCAP and its flow cache into a run folder.

The run folder::

    run.json       the configuration, inputs (paths and artifact ids), split, loss weights, initialisation, provenance
    config.toml    the resolved configuration: `bevmod train --config run/config.toml` repeats the run
    log.txt        the run's log
    last.pt        model checkpoint after the latest epoch (bevmod_model format: loads with load_checkpoint)
    best.pt        model checkpoint of the epoch with the best validation moving IoU
    state.pt       everything --resume needs (bevmod_train.state)
    metrics.jsonl  one JSON object per epoch; metrics.csv the same as a table
    curves.png     loss and IoU per epoch
    .lock          locked by the one `bevmod train` writing the folder

What a rerun or --resume makes of a folder a run left part-way: `bevmod_train.folder`.
"""

from __future__ import annotations

import contextlib
import json
import random
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader, Subset

from bevmod_core.atomic import atomic_path
from bevmod_core.errors import ConfigError, InputError
from bevmod_core.flowcache import FlowCacheReader
from bevmod_core.kitti import VEHICLE_CLASSES
from bevmod_core.labels import LabelsReader
from bevmod_core.progress import NullProgress, Progress
from bevmod_core.provenance import make_provenance, sha256_file
from bevmod_core.samples import check_pair, usable_samples
from bevmod_model import (
    OUTPUT_CHANNELS,
    ArtifactRef,
    BEVModNet,
    TrainingRecord,
    build_model,
    load_imagenet,
)
from bevmod_model.runtime import cpu_has_bf16, memory_format
from bevmod_model.views import DepthNet, LiftSplat
from bevmod_train import distributed
from bevmod_train.config import TrainConfig
from bevmod_train.data import FrameDataset, check_front_view_classes, prepare, split_drives, target_classes
from bevmod_train.folder import (
    ATTEMPT_FILES,
    RUN_FORMAT,
    epoch_of,
    lock,
    prior_run,
    read_run,
    remove_partials,
    run_json,
)
from bevmod_train.loop import Parts, fit
from bevmod_train.loss import ChannelWeights, DepthLoss, WeightedBCE
from bevmod_train.optim import build_optimizer, build_scheduler
from bevmod_train.records import RunLog, drives_in_words, write_curves, write_metrics
from bevmod_train.result import EpochScore, TrainingResult
from bevmod_train.sampler import EpochSampler
from bevmod_train.settings import CONFIG_FILE, write_config_file
from bevmod_train.state import load_state, restore_random_states


def train(
    labels_path: str | Path,
    flow_path: str | Path,
    out_dir: str | Path,
    config: TrainConfig,
    progress: Progress | None = None,
    resume: bool = False,
) -> TrainingResult:
    """Train ``config`` on the labels and flow cache into ``out_dir``; with ``resume``, continue the run there.

    Launched by ``torchrun`` it trains with DDP, one process per device, rank 0
    writing the run. Returns how it ended (also the last line of ``log.txt``).
    """
    processes = distributed.start(config.device)
    try:
        with LabelsReader(Path(labels_path)) as labels, FlowCacheReader(Path(flow_path)) as flow:
            return _train(labels, flow, Path(out_dir), config, progress or NullProgress(), resume, processes)
    finally:
        distributed.stop(processes)


def load_run_config(run_dir: str | Path) -> TrainConfig:
    """The configuration a run was started with (what ``--resume`` continues)."""
    return TrainConfig.from_dict(read_run(Path(run_dir))["config"])


def _train(
    labels: LabelsReader,
    flow: FlowCacheReader,
    run_dir: Path,
    config: TrainConfig,
    progress: Progress,
    resume: bool,
    processes: distributed.Processes,
) -> TrainingResult:
    check_pair(labels, flow)
    check_front_view_classes(labels, config)
    inputs = _inputs(labels, flow, config)
    with contextlib.ExitStack() as stack:
        if processes.is_main:  # one writer per run folder, from before its first file to the summary
            stack.enter_context(lock(run_dir, resume))
            remove_partials(run_dir)
        stored, has_state = prior_run(run_dir, config, inputs, resume, processes.is_main)
        return _run(labels, flow, run_dir, config, progress, processes, inputs, stored, has_state)


def _run(
    labels: LabelsReader,
    flow: FlowCacheReader,
    run_dir: Path,
    config: TrainConfig,
    progress: Progress,
    processes: distributed.Processes,
    inputs: dict[str, Any],
    stored: dict[str, Any] | None,
    has_state: bool,
) -> TrainingResult:
    """The run itself, its folder locked and checked: continued from state.pt, or started (again) from epoch 0."""
    train_set, val_set, split = _datasets(labels, flow, config, progress)
    fractions = tuple(stored["loss_weights_from"]) if stored else train_set.prepared.positive_fractions()
    weights = ChannelWeights.from_frequencies(OUTPUT_CHANNELS, fractions, config.enet_c)
    provenance = make_provenance("train", config.to_dict(), inputs)
    depth_supervision = _depth_supervision(config, train_set)
    run = {
        "format": RUN_FORMAT,
        "config": config.to_dict(),
        "inputs": inputs,
        "split": split,
        "samples": {"train": len(train_set), "val": len(val_set)},
        "loss_weights_from": list(fractions),
        "loss_weights": weights.to_dict(),
        "initialisation": _initialisation(config),
        "depth_supervision": depth_supervision,
        "processes": processes.world,
        "device": str(processes.device),
        "precision": computed_precision(config, processes.device),  # what --precision auto chose on this hardware
        "provenance": provenance,
    }
    log = RunLog(run_dir / "log.txt", progress.log) if processes.is_main else (lambda message: None)
    record = TrainingRecord(
        variant=config.variant,
        preset=config.preset,
        classes=target_classes(config),
        labels=ArtifactRef(str(labels.path), labels.artifact_id),
        flow=ArtifactRef(str(flow.path), flow.artifact_id),
        flow_settings=dict(flow.config),
        train_drives=tuple(split["train"]),
        val_drives=tuple(split["val"]),
        depth_supervision=depth_supervision,
        train_config=config.to_dict(),
        provenance=provenance,
    )
    parts = _parts(config, processes, train_set, val_set, weights, run_dir, record, log, progress, has_state)

    start_epoch = 0
    if has_state:
        best_on_disk = epoch_of(run_dir / "best.pt")  # before the random states are restored: it builds a model
        start_epoch = _restore(parts, load_state(run_dir / "state.pt"))
        log(f"resumed {run_dir} after epoch {start_epoch} of {config.epochs}")
        _forget_a_lost_best(parts, best_on_disk, start_epoch)
    elif processes.is_main:
        for name in ATTEMPT_FILES:  # of an attempt stopped before its first state.pt: this one rewrites them
            (run_dir / name).unlink(missing_ok=True)
        with atomic_path(run_dir / "run.json") as tmp:
            tmp.write_text(run_json(run))
        with atomic_path(run_dir / CONFIG_FILE) as tmp:
            write_config_file(config, tmp)
        if stored is not None:
            log(f"restarted {run_dir} from epoch 0: the run had stopped before the training state of its first epoch")
        _log_setup(log, run, config, labels, processes)

    status = fit(parts, start_epoch)
    result = TrainingResult(
        status=status,
        run=run_dir,
        epochs_done=parts.history[-1]["epoch"] if parts.history else 0,
        best=EpochScore.of(parts.history[parts.best["epoch"] - 1]) if parts.best["epoch"] else None,
        last=EpochScore.of(parts.history[-1]) if parts.history else None,
        samples={"train": len(train_set), "val": len(val_set)},
        split=split,
        initialisation=_initialisation(config),
        processes=processes.world,
        device=str(processes.device),
    )
    if processes.is_main and parts.history:
        write_metrics(run_dir, parts.history)
        write_curves(run_dir, parts.history)
        summary = result.to_dict()
        log(f"summary: {json.dumps({**summary, 'split': {part: _drives(d) for part, d in split.items()}})}")
    return result


def _inputs(labels: LabelsReader, flow: FlowCacheReader, config: TrainConfig) -> dict[str, Any]:
    """What the run is made from, as recorded in run.json, the checkpoints and the provenance."""
    pretrained = None
    if config.pretrained is not None:
        path = Path(config.pretrained)
        if not path.is_file():
            raise InputError("ImageNet weights file does not exist", path)
        pretrained = {"path": str(path), "sha256": sha256_file(path)}
    return {
        "labels": {"path": str(labels.path), "artifact_id": labels.artifact_id},
        "flow": {"path": str(flow.path), "artifact_id": flow.artifact_id},
        "pretrained": pretrained,
    }


def _datasets(
    labels: LabelsReader, flow: FlowCacheReader, config: TrainConfig, progress: Progress
) -> tuple[FrameDataset, FrameDataset, dict[str, list[str]]]:
    """The training set (augmented) and the validation set, split by drive, prepared once at the model's sizes."""
    samples = usable_samples(labels, flow)
    if not samples:
        raise InputError("no frame has an image, a predecessor and cached flow", labels.path)
    train_drives, val_drives = split_drives(sorted({s.drive for s in samples}), config)
    train_samples = [s for s in samples if s.drive in train_drives]
    if len(train_samples) < config.batch_size:
        raise ConfigError(f"{len(train_samples)} training samples make no full batch of {config.batch_size}")
    val_samples = [s for s in samples if s.drive in val_drives]
    train_set = FrameDataset(prepare(labels, flow, train_samples, config, progress, "training"), config, augment=True)
    val_set = FrameDataset(prepare(labels, flow, val_samples, config, progress, "validation"), config, augment=False)
    return train_set, val_set, {"train": train_drives, "val": val_drives}


def _parts(
    config: TrainConfig,
    processes: distributed.Processes,
    train_set: FrameDataset,
    val_set: FrameDataset,
    weights: ChannelWeights,
    run_dir: Path,
    record: TrainingRecord,
    log: Callable[[str], None],
    progress: Progress,
    resume: bool,
) -> Parts:
    """The network (the same on every process, from the seed), its optimiser, schedule and loaders."""
    if config.batch_size % processes.world:
        raise ConfigError(f"batch size {config.batch_size} does not split evenly over {processes.world} processes")
    batch = config.batch_size // processes.world
    if processes.device.type == "cpu":  # the loaders run in this process: the samples are prepared in memory
        torch.set_num_threads(distributed.cpu_threads(config.threads, 0, processes.world))
    torch.manual_seed(config.seed)
    np.random.seed(config.seed)
    random.seed(config.seed)
    net = build_model(config.model)
    start_output_at_the_prior(net, weights)
    if config.pretrained and not resume:
        load_imagenet(net, config.pretrained)
    net.to(processes.device)
    model = net if processes.world == 1 else DistributedDataParallel(net, device_ids=_device_ids(processes))
    sampler = EpochSampler(train_set, processes.rank, processes.world, config.seed)
    optimizer = build_optimizer(list(model.parameters()), config)
    amp_dtype = _amp_dtype(config, processes.device)
    layout = memory_format(processes.device, bf16=amp_dtype == torch.bfloat16)
    net.to(memory_format=layout)  # type: ignore[call-overload]
    val_share = Subset(val_set, range(processes.rank, len(val_set), processes.world))
    return Parts(
        config=config,
        net=net,
        model=model,
        optimizer=optimizer,
        scheduler=build_scheduler(optimizer, config, steps_per_epoch=len(sampler) // batch),
        scaler=torch.amp.GradScaler(processes.device.type, enabled=amp_dtype == torch.float16),
        criterion=WeightedBCE(weights).to(processes.device),
        depth_loss=_depth_loss(config, net, train_set).to(processes.device) if config.depth_weight > 0 else None,
        sampler=sampler,
        train_loader=_loader(train_set, batch, processes, sampler=sampler),
        val_loader=_loader(val_share, batch, processes),
        processes=processes,
        amp_dtype=amp_dtype,
        memory_format=layout,
        run_dir=run_dir,
        record=record,
        log=log,
        progress=progress if processes.is_main else NullProgress(),
    )


def _restore(parts: Parts, state: dict[str, Any]) -> int:
    """Load the training state into ``parts``; returns the number of epochs done."""
    parts.net.load_state_dict(state["model"])
    parts.optimizer.load_state_dict(state["optimizer"])
    parts.scheduler.load_state_dict(state["scheduler"])
    parts.scaler.load_state_dict(state["scaler"])
    restore_random_states(state["random"])
    parts.history, parts.best = state["history"], state["best"]
    return int(state["epochs_done"])


def _forget_a_lost_best(parts: Parts, best_on_disk: int | None, epochs_done: int) -> None:
    """Make the state agree with best.pt when the run stopped between writing best.pt and state.pt.

    The loop writes last.pt, best.pt, then state.pt, each atomically. A stop
    between best.pt and state.pt leaves best.pt of the epoch this resume
    redoes, the earlier best checkpoint overwritten: the redone epoch is then
    taken as the best (as it was when first done), so best.pt is rewritten
    from it and the summary names the epoch best.pt holds. On CPU the redone
    epoch is bit-identical, and so is the run.
    """
    if best_on_disk == epochs_done + 1 and parts.best["epoch"] != best_on_disk:
        parts.best = {"epoch": None, "val_moving_iou_at_threshold": None}
        parts.log(
            f"best.pt holds epoch {best_on_disk}, stopped before its state was saved: that epoch is redone as the best"
        )


def start_output_at_the_prior(net: BEVModNet, weights: ChannelWeights) -> None:
    """Set the bias of the network's last layer (the decoder's final transposed conv) to the loss's prior logits."""
    output_layer = net.decoder.stages[-1].up
    bias = output_layer.bias if isinstance(output_layer, torch.nn.ConvTranspose2d) else None
    if bias is None or bias.shape != (len(weights.channels),):
        raise RuntimeError(f"the model's output layer has no bias of {len(weights.channels)} channels to initialise")
    with torch.no_grad():
        bias.copy_(torch.tensor(weights.prior_logits()))


def _initialisation(config: TrainConfig) -> str:
    if config.pretrained:
        return f"from ImageNet: both encoders from the torchvision resnet18 weights {config.pretrained}"
    return "from scratch: random weights, no --pretrained file (the paper starts from ImageNet)"


def _drives(names: list[str]) -> str:
    return drives_in_words(names, "run.json")


def _log_setup(
    log: Any, run: dict[str, Any], config: TrainConfig, labels: LabelsReader, processes: distributed.Processes
) -> None:
    model, grid = config.model, config.model.grid
    log(
        f"bevmod train: preset {config.preset}, variant {config.variant}, {config.epochs} epochs, batch "
        f"{config.batch_size} over {processes.world} process(es) on {processes.device} in {run['precision']} "
        f"({torch.get_num_threads()} "
        f"threads; samples prepared by {config.workers} worker processes), {config.optimizer} "
        f"lr {config.lr} ({config.schedule})"
    )
    log(f"initialised {run['initialisation']}")
    classes = ", ".join(VEHICLE_CLASSES) if config.classes == "vehicles" else "all labelled classes"
    log(
        f"data: {run['samples']['train']} training samples ({_drives(run['split']['train'])}), "
        f"{run['samples']['val']} validation samples ({_drives(run['split']['val'])}); classes: {classes}"
    )
    if model.head == "front":
        log(f"targets: front-view label maps resized to the input size {model.input_size[0]}x{model.input_size[1]}")
    else:
        how = "as they are" if labels.grid == grid else "resampled by majority of area"
        log(
            f"targets: labels' BEV grid ({labels.grid.cell} m cells, {labels.grid.rows}x{labels.grid.cols}) {how} "
            f"onto the model's ({grid.cell} m cells, {grid.rows}x{grid.cols})"
        )
    if run["depth_supervision"]:
        log(f"depth: {run['depth_supervision']}")
    log(
        f"loss weights (ENet's 1/ln({config.enet_c:g} + p)): "
        + "; ".join(
            f"{name} p={w['positive_fraction']:.4f} positive {w['positive_weight']:.2f} negative {w['negative_weight']:.2f}"
            for name, w in run["loss_weights"].items()
        )
    )
    if config.class_weights:
        log("cells of " + ", ".join(f"{name} x{w:g}" for name, w in config.class_weights) + " in the BCE")


def computed_precision(config: TrainConfig, device: torch.device) -> str:
    """The precision the run computes in: fp32, bf16 or fp16 (``config.precision`` resolved on ``device``)."""
    return {None: "fp32", torch.bfloat16: "bf16", torch.float16: "fp16"}[_amp_dtype(config, device)]


def _amp_dtype(config: TrainConfig, device: torch.device) -> torch.dtype | None:
    """The autocast dtype of ``config.precision`` on ``device``; None for fp32."""
    if config.precision == "fp32":
        return None
    if config.precision == "bf16":
        return torch.bfloat16
    if device.type == "cuda":
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return torch.bfloat16 if cpu_has_bf16() else None


def _depth_supervision(config: TrainConfig, train_set: FrameDataset) -> str | None:
    """How the depth head learns, in words (None: unsupervised or no depth head)."""
    if config.depth_weight == 0:
        return None
    with_depth, total = train_set.prepared.frames_with_depth, len(train_set)
    return (
        f"cross-entropy against projected Velodyne returns (weight {config.depth_weight:g}) on {with_depth} of "
        f"{total} training frames; frames without a scan train without the depth loss"
    )


def _depth_loss(config: TrainConfig, net: BEVModNet, train_set: FrameDataset) -> DepthLoss:
    """The LiDAR depth loss on the lift's bins; refused when no training frame has a depth map to learn from."""
    if train_set.prepared.frames_with_depth == 0:
        raise InputError(
            "variant 'depth' learns depth from LiDAR, and no training frame has a depth map (no Velodyne scans)",
            hint="label drives with velodyne_points (bevmod synth writes them), or train variant 'lift'",
        )
    view = net.view_transform
    assert isinstance(view, LiftSplat)
    return DepthLoss(view.depths, DepthNet.STRIDE)


def _device_ids(processes: distributed.Processes) -> list[int] | None:
    return [processes.device.index] if processes.device.type == "cuda" else None


def _loader(
    dataset: Any, batch: int, processes: distributed.Processes, sampler: EpochSampler | None = None
) -> DataLoader:
    """Batches from the prepared samples, made in this process (augmenting small tensors costs little)."""
    return DataLoader(
        dataset,
        batch_size=batch,
        sampler=sampler,
        shuffle=False,
        drop_last=sampler is not None,
        num_workers=0,
        pin_memory=processes.device.type == "cuda",
    )

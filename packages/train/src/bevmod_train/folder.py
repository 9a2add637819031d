"""The run folder: which run it holds, its lock, and whether a command continues it, starts it again or is refused.

A folder goes through these states, each one a rerun or ``--resume`` can take up:

=====================================  =============================================================
empty, or no run.json                  a new run (a kill before run.json leaves nothing to keep)
run.json, no state.pt                  stopped before its first epoch's state: the same command, or
                                       --resume, starts it again from epoch 0 in place; other options
                                       or inputs are refused
run.json and state.pt                  --resume continues after the last saved epoch; the same command
                                       is refused (it would overwrite a run). last.pt and best.pt may
                                       be one epoch ahead (a stop between them and state.pt): that
                                       epoch is redone and they are rewritten
=====================================  =============================================================

Files are written whole or not at all (`bevmod_core.atomic.atomic_path`); the
temporary ``.NAME.PID.partial`` files a killed run leaves are removed by the
next run on the folder, under its lock.
"""

from __future__ import annotations

import contextlib
import json
from pathlib import Path
from typing import Any

from bevmod_core.atomic import exclusive_lock, writable_folder
from bevmod_core.errors import BevmodError, ConfigError, DamagedArtifactError, InputError, StaleArtifactError
from bevmod_core.provenance import sha256_json
from bevmod_model import load_checkpoint
from bevmod_train.config import TrainConfig

RUN_FORMAT = "bevmod.train-run/1"
RESUMABLE_CHANGES = ("workers", "threads", "device")  # speed, not the computation (threads, device: its last bits)
ATTEMPT_FILES = ("last.pt", "best.pt", "metrics.jsonl", "metrics.csv", "curves.png")  # what epochs write


def read_run(run_dir: Path) -> dict[str, Any]:
    """The folder's run.json; a folder without one, or a damaged one, is one line."""
    path = run_dir / "run.json"
    try:
        run = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError("not a training run (no run.json)", run_dir) from None
    except NotADirectoryError:
        raise InputError("not a training run (a file, not a run folder)", run_dir) from None
    except OSError as exc:
        raise InputError(f"run.json cannot be read ({exc.strerror or exc})", path) from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"run.json is not JSON ({exc})", path) from None
    if not isinstance(run, dict) or run.get("format") != RUN_FORMAT:
        found = run.get("format") if isinstance(run, dict) else type(run).__name__
        raise InputError(f"not a bevmod training run (format {found!r}, expected {RUN_FORMAT!r})", path)
    if not isinstance(run.get("config"), dict) or not isinstance(run.get("inputs"), dict):
        raise InputError("run.json lacks the run's config or inputs", path)
    recorded = run.pop("sha256", None)  # runs of bevmod before 0.3.0 recorded none
    if recorded is not None and recorded != sha256_json(run):
        raise DamagedArtifactError(
            "run.json does not match the checksum recorded when it was written (the run folder is damaged)",
            path,
            hint="train again into a new folder; its checkpoints are checked on their own (bevmod info --verify)",
        )
    return run


def run_json(run: dict[str, Any]) -> str:
    """run.json's text: the run's record with a checksum of it, which `read_run` checks."""
    return json.dumps({**run, "sha256": sha256_json(run)}, indent=2)


def lock(run_dir: Path, resume: bool) -> contextlib.AbstractContextManager[None]:
    """The run folder's lock (a second `bevmod train` on it is one line); a resume needs a run there first."""
    if resume:
        read_run(run_dir)  # so that resuming a folder that holds no run creates none
    return exclusive_lock(writable_folder(run_dir, "run folder") / ".lock", "train", run_dir)


def remove_partials(run_dir: Path) -> None:
    """Temporary files of a killed run (`atomic_path` names them .NAME.PID.partial): never complete, never read."""
    for path in run_dir.glob(".*.partial"):
        path.unlink(missing_ok=True)


def prior_run(
    run_dir: Path, config: TrainConfig, inputs: dict[str, Any], resume: bool, is_main: bool
) -> tuple[dict[str, Any] | None, bool]:
    """What the folder holds: (the run.json of this same run, or None; whether state.pt is there to continue).

    A run without state.pt stopped before its first epoch's state: a rerun of
    the same command, or --resume, starts it again from epoch 0 in place.
    """
    has_state = (run_dir / "state.pt").exists()
    if resume:
        return check_same_run(run_dir, config, inputs, resuming=True, from_scratch=not has_state), has_state
    if not is_main or not (run_dir / "run.json").exists():  # rank 0 alone checks the folder; the others follow
        return None, False
    if has_state:
        raise ConfigError(
            "the output folder already holds a run",
            run_dir,
            hint=f"continue it with --resume {run_dir}, or choose another --out",
        )
    return check_same_run(run_dir, config, inputs, resuming=False, from_scratch=True), False


def check_same_run(
    run_dir: Path, config: TrainConfig, inputs: dict[str, Any], resuming: bool, from_scratch: bool
) -> dict[str, Any]:
    """The folder's run.json, refused unless it is this configuration (speed aside) on these inputs."""
    run = read_run(run_dir)
    stored = TrainConfig.from_dict(run["config"])
    kept = config.with_changes(**{name: getattr(stored, name) for name in RESUMABLE_CHANGES})
    if kept != stored:
        changed = ", ".join(name for name in stored.to_dict() if kept.to_dict()[name] != stored.to_dict()[name])
        if resuming:
            raise ConfigError(
                f"a resumed run keeps its configuration; changed: {changed}",
                run_dir,
                hint=f"only {', '.join(RESUMABLE_CHANGES)} may change",
            )
        raise ConfigError(
            f"the output folder holds a run stopped before its first epoch, made with other options (changed: {changed})",
            run_dir,
            hint="rerun it with its own options (in run.json) to restart it, or choose another --out",
        )
    for name in ("labels", "flow"):
        if run["inputs"][name]["artifact_id"] != inputs[name]["artifact_id"]:
            raise StaleArtifactError(
                f"the run was trained on {name} {run['inputs'][name]['artifact_id']} "
                f"({run['inputs'][name]['path']}), not on this file ({inputs[name]['artifact_id']})",
                inputs[name]["path"],
            )
    before, now = run["inputs"].get("pretrained"), inputs["pretrained"]  # the same path: the config is the same
    if from_scratch and now is not None and (before or {}).get("sha256") != now["sha256"]:  # ImageNet loads again
        raise StaleArtifactError(
            f"the ImageNet weights file changed since the run started (sha256 {now['sha256'][:12]}, "
            f"run.json has {(before or {}).get('sha256', 'none')[:12]})",
            now["path"],
        )
    return run


def epoch_of(checkpoint: Path) -> int | None:
    """The epoch a checkpoint of the run holds, None if it is absent or unreadable."""
    try:
        return load_checkpoint(checkpoint).record.epoch
    except BevmodError:  # absent or damaged: not written by a lost epoch, since every write is atomic
        return None

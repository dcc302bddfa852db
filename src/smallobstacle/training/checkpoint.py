"""Training checkpoints that survive ``kill -9``: safetensors tensors + a JSON of the rest.

A checkpoint is a folder ``checkpoint/`` holding

* ``weights.safetensors``: the :class:`~smallobstacle.models.two_stage.TwoStageNet` state
  dict (keys ``stage1.``, ``stage2.``, ``flow.``), never pickle;
* ``optimizer.safetensors``: every tensor of the optimiser's state, keyed
  ``PARAM_INDEX.NAME`` (e.g. ``12.exp_avg``), and the torch RNG states;
* ``state.json``: epoch, step, elapsed seconds, the optimiser's scalar state and
  ``param_groups``, the numpy generator's state, the metrics so far.

It is written to ``checkpoint.tmp/``, and then swapped in by two renames
(``checkpoint`` → ``checkpoint.old``, ``checkpoint.tmp`` → ``checkpoint``), so at every
instant one complete checkpoint exists: :func:`latest_checkpoint` takes ``checkpoint``,
or ``checkpoint.old`` when a kill fell between the renames.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from smallobstacle.frame import InputError

NAME = "checkpoint"


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> tuple[dict, dict]:
    state = optimizer.state_dict()
    tensors, scalars = {}, {}
    for index, values in state["state"].items():
        for key, value in values.items():
            if torch.is_tensor(value):
                tensors[f"{index}.{key}"] = value.detach().cpu().contiguous()
            else:
                scalars[f"{index}.{key}"] = value
    return tensors, {"scalars": scalars, "param_groups": state["param_groups"]}


def save_checkpoint(out: Path, net: torch.nn.Module, optimizer: torch.optim.Optimizer,
                    state: dict) -> Path:
    """Write a checkpoint of ``net``, ``optimizer`` and the JSON-able ``state`` in ``out``."""
    out = Path(out)
    tmp, final, old = out / f"{NAME}.tmp", out / NAME, out / f"{NAME}.old"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    save_file({k: v.detach().cpu().contiguous() for k, v in net.state_dict().items()},
              str(tmp / "weights.safetensors"))
    tensors, optim_json = _optimizer_tensors(optimizer)
    tensors["rng.torch"] = torch.get_rng_state()
    save_file(tensors, str(tmp / "optimizer.safetensors"))
    (tmp / "state.json").write_text(json.dumps({**state, "optimizer": optim_json}))
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        final.replace(old)
    tmp.replace(final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def latest_checkpoint(out: Path) -> Path | None:
    """The complete checkpoint folder in ``out`` (see the module docstring), or None."""
    for name in (NAME, f"{NAME}.old"):
        folder = Path(out) / name
        if all((folder / f).is_file() for f in ("weights.safetensors", "optimizer.safetensors",
                                                  "state.json")):
            return folder
    return None


def load_checkpoint(folder: Path, net: torch.nn.Module,
                    optimizer: torch.optim.Optimizer) -> dict:
    """Restore ``net``, ``optimizer`` and the torch RNG from ``folder``; returns its state."""
    try:
        state = json.loads((folder / "state.json").read_text())
        net.load_state_dict(load_file(str(folder / "weights.safetensors")))
        tensors = load_file(str(folder / "optimizer.safetensors"))
    except (OSError, ValueError, RuntimeError) as e:
        raise InputError(f"{folder}: cannot resume from this checkpoint: "
                         f"{e}".splitlines()[0]) from None
    torch.set_rng_state(tensors.pop("rng.torch"))
    optim = state.pop("optimizer")
    per_param: dict[int, dict] = {}
    for key, value in tensors.items():
        index, name = key.split(".", 1)
        per_param.setdefault(int(index), {})[name] = value
    for key, value in optim["scalars"].items():
        index, name = key.split(".", 1)
        per_param.setdefault(int(index), {})[name] = value
    try:
        optimizer.load_state_dict({"state": per_param, "param_groups": optim["param_groups"]})
    except (ValueError, KeyError) as e:
        detail = str(e).splitlines()[0]
        raise InputError(f"{folder}: the checkpoint's optimiser does not fit this run "
                         f"({detail}); start a new --out folder") from None
    return state

"""Warm start across observation layouts: keep the input columns of the terms both layouts share.

A policy trained on the ``full`` actor layout knows how to track; a deployable ``robot`` policy sees
the same terms minus the estimated ones (base linear velocity, anchor position). Rather than train the
robot-side policy from scratch, ``transfer_state`` cuts the dropped terms' columns out of every tensor
that reads the observation (the normaliser's statistics, each expert's first layer, the gate's first
layer). A dropped column then reads exactly as an input at its running mean (normalised 0) would, so
the transferred policy starts as the old one with those inputs held at their average.

Terms are matched by name and size (the layouts' JSON, ``kernels.observations.layout_to_json``). The
new layout may drop terms and keep the rest in order; a term the old policy never saw is refused, as
there is no weight to give it.
"""

from __future__ import annotations

import json

import torch


class LayoutTransferError(ValueError):
    """The checkpoint's layout cannot be carried onto the model's (a new term, a size change, ...)."""


def layout_terms(layout_json: str) -> list[tuple[str, int]]:
    """(name, size) of every term of a layout JSON, in column order."""
    return [(t["name"], int(t["size"])) for t in json.loads(layout_json)["terms"]]


def shared_columns(old: list[tuple[str, int]], new: list[tuple[str, int]]) -> list[int]:
    """For every column of ``new``, the column of ``old`` that holds the same term entry."""
    start, c = {}, 0
    for name, size in old:
        start[name] = (c, size)
        c += size
    cols: list[int] = []
    for name, size in new:
        if name not in start:
            raise LayoutTransferError(
                f"term {name!r} is not in the checkpoint's layout: no weights for it (check --env.actor_obs "
                "and --env.com_aware against the checkpoint's)"
            )
        c0, old_size = start[name]
        if old_size != size:
            raise LayoutTransferError(f"term {name!r} has {old_size} columns in the checkpoint, {size} now")
        cols.extend(range(c0, c0 + size))
    if cols != sorted(cols):
        raise LayoutTransferError("the new layout reorders the checkpoint's terms; only dropping terms works")
    return cols


def group_columns(saved: dict | None, new: dict[str, list[tuple[str, int]]]) -> dict[str, list[int]]:
    """``shared_columns`` for every observation group of ``new`` (e.g. "policy", "critic"), against the
    checkpoint's stored layouts ``saved`` (group -> layout JSON)."""
    cols = {}
    for group, terms in new.items():
        try:
            old = layout_terms((saved or {})[group])
        except (KeyError, TypeError, ValueError) as e:
            raise LayoutTransferError(
                f"the checkpoint records no readable {group!r} observation layout ({type(e).__name__}): "
                "cannot match terms by name"
            ) from e
        try:
            cols[group] = shared_columns(old, terms)
        except LayoutTransferError as e:
            raise LayoutTransferError(f"{group} observations: {e}") from None
    return cols


def transfer_state(
    old_state: dict[str, torch.Tensor], new_state: dict[str, torch.Tensor], cols: list[int], old_dim: int
) -> dict[str, torch.Tensor]:
    """``old_state`` reshaped to ``new_state``'s shapes: a tensor whose shape differs only in one axis
    of size ``old_dim`` (the observation width) keeps the ``cols`` of that axis; every other tensor is
    copied as is. Keys and every other shape must agree."""
    if set(old_state) != set(new_state):
        raise LayoutTransferError(
            f"model parameters differ: checkpoint only {sorted(set(old_state) - set(new_state))}, "
            f"model only {sorted(set(new_state) - set(old_state))}"
        )
    index = torch.as_tensor(cols, dtype=torch.long)
    out = {}
    for key, new in new_state.items():
        old = old_state[key]
        if old.shape == new.shape:
            out[key] = old.clone()
            continue
        axes = [a for a, (o, n) in enumerate(zip(old.shape, new.shape, strict=False)) if o != n]
        one_axis = old.dim() == new.dim() and len(axes) == 1
        if not one_axis or old.shape[axes[0]] != old_dim or new.shape[axes[0]] != len(cols):
            raise LayoutTransferError(
                f"another architecture: {key} is {tuple(old.shape)} in the checkpoint, {tuple(new.shape)} "
                f"in this run, which keeping {len(cols)} of its {old_dim} observation columns cannot "
                "explain (give the checkpoint's --preset and model sizes)"
            )
        out[key] = old.index_select(axes[0], index.to(old.device)).clone()
    return out

"""The only classes a config (from a checkpoint or a run) may name: ``class_name`` strings are never imported
blindly, since rsl-rl's ``resolve_class`` would call anything (``"builtins:print"``, ``"os:system"``)."""

from __future__ import annotations

from collections.abc import Callable

from fast_warp.training.checkpoint import CheckpointError

# The project's own models, distribution and algorithms (and the rsl-rl ones they build on).
ALLOWED_CLASSES = frozenset(
    {
        "rsl_rl.models:MLPModel",
        "fast_warp.training.moe:MoEModel",
        "fast_warp.training.moe:TrackingMLPModel",
        "fast_warp.training.residual:ResidualModel",
        "rsl_rl.modules.distribution:GaussianDistribution",
        "fast_warp.training.distribution:GaussianDistribution",
        "fast_warp.training.ppo:FastPPO",
        "fast_warp.training.adapt_ppo:AdaptPPO",
    }
)
# Names earlier versions wrote into checkpoints (key: old ``class_name``, value: today's): accepted on load
# and rewritten, so old adapted checkpoints still validate and resolve although the module was renamed.
RENAMED_CLASSES = {"fast_warp.training.fast_ppo:AdaptPPO": "fast_warp.training.adapt_ppo:AdaptPPO"}


class UnknownClassError(CheckpointError):
    """A config names a class outside ``ALLOWED_CLASSES`` (or another importable callable)."""


def check_classes(cfg: object, where: str = "config") -> None:
    """Raise ``UnknownClassError`` if ``cfg`` (nested dicts/lists) names any class or callable that rsl-rl
    would import and is not in the allow-list: every ``class_name``, ``*_func`` strings, another logger."""
    for path, key, value in _items(cfg, ""):
        bad = (
            (key == "class_name" and value not in ALLOWED_CLASSES and value not in RENAMED_CLASSES)
            or (key.endswith("_func") and isinstance(value, str))
            or (path == ".logger" and value not in ("tensorboard", None))
        )
        if bad:
            raise UnknownClassError(
                f"{where}: {path.lstrip('.')} = {value!r} is not one of fast_warp's classes "
                f"({', '.join(sorted(ALLOWED_CLASSES))})"
            )


def allowed_config(cfg: object, where: str = "config") -> object:
    """``cfg`` checked against the allow-list (``check_classes``), as a copy with earlier versions'
    class names replaced by today's (``upgrade_class_names``): what every consumer of a config uses."""
    check_classes(cfg, where)
    return upgrade_class_names(cfg)


def resolve_allowed(cfg: dict, where: str = "config") -> tuple[Callable, dict]:
    """rsl-rl's ``resolve_class`` for an allow-listed ``cfg`` (nested configs checked too)."""
    from rsl_rl.utils import resolve_class

    return resolve_class(allowed_config(cfg, where))


def upgrade_class_names(cfg: object) -> object:
    """A copy of ``cfg`` (nested dicts/lists) with every renamed ``class_name`` (``RENAMED_CLASSES``) replaced
    by today's; anything else is returned as is."""
    if isinstance(cfg, dict):
        out = {k: upgrade_class_names(v) for k, v in cfg.items()}
        name = out.get("class_name")
        if isinstance(name, str):
            out["class_name"] = RENAMED_CLASSES.get(name, name)
        return out
    if isinstance(cfg, list | tuple):
        return type(cfg)(upgrade_class_names(v) for v in cfg)
    return cfg


def _items(node: object, path: str):
    if isinstance(node, dict):
        for k, v in node.items():
            sub = f"{path}.{k}"
            if isinstance(v, dict | list | tuple):
                yield from _items(v, sub)
            else:
                yield sub, str(k), v
    elif isinstance(node, list | tuple):
        for i, v in enumerate(node):
            yield from _items(v, f"{path}[{i}]")

import enum
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from fast_warp import config_cli as cc


class Solver(enum.Enum):
    NEWTON = "newton"
    CG = "cg"


@dataclass(frozen=True)
class Inner:
    hidden_dims: tuple[int, ...] = (512, 256)  # expert hidden layers
    # ratio of the gate hidden size
    gate_ratio: float = 0.5


@dataclass(frozen=True)
class Env:
    num_worlds: int = 16  # parallel worlds
    com_aware: bool = True
    solver: Solver = Solver.NEWTON
    motions: str = field(default="bundled", metadata={"help": "npz file or 'bundled'"})
    ranges: tuple[float, float] = (0.0, 1.0)
    device: str | None = None


@dataclass(frozen=True)
class Train:
    learning_rate: float = 1e-3
    schedule: Literal["adaptive", "fixed"] = "adaptive"
    names: list[str] = field(default_factory=lambda: ["a", "b"])
    out: Path = Path("runs")
    actor: Inner = field(default_factory=Inner)


@dataclass(frozen=True)
class Run:
    name: str = "x"
    env: Env = field(default_factory=Env)
    train: Train = field(default_factory=Train)


def test_no_args_returns_defaults():
    assert cc.parse_args(Run(), []) == Run()


def test_nested_overrides_of_every_kind():
    argv = ["--env.num_worlds", "64", "--env.com_aware", "false", "--train.learning_rate=3e-4",
            "--train.actor.hidden_dims", "128,64,32", "--env.solver", "cg", "--train.schedule", "fixed",
            "--env.ranges", "-1,2.5", "--train.names", "x,y,z", "--train.out", "/tmp/r", "--name", "run7",
            "--env.device", "cuda:0"]  # fmt: skip
    cfg = cc.parse_args(Run(), argv)
    assert cfg.env == Env(64, False, Solver.CG, "bundled", (-1.0, 2.5), "cuda:0")
    assert cfg.train.learning_rate == 3e-4 and cfg.train.schedule == "fixed"
    assert cfg.train.actor.hidden_dims == (128, 64, 32) and cfg.train.names == ["x", "y", "z"]
    assert cfg.train.out == Path("/tmp/r") and cfg.name == "run7"
    assert cc.parse_args(Run(), ["--env.com_aware"]).env.com_aware is True  # bare flag = true
    assert cc.parse_args(Run(), ["--env.device", "none"]).env.device is None
    assert cc.parse_args(Run(), ["--env.num_worlds", "4e3"]).env.num_worlds == 4000


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--env.num_worlds", "1.5"], "expected int"),
        (["--env.com_aware", "maybe"], "expected true/false"),
        (["--train.schedule", "cosine"], "not one of ['adaptive', 'fixed']"),
        (["--env.solver", "lu"], "not one of ['newton', 'cg']"),
        (["--env.ranges", "1,2,3"], "expected 2 comma-separated values"),
        (["--env.num_wrlds", "4"], "did you mean --env.num_worlds"),
        (["--train.lerning_rate", "4"], "did you mean --train.learning_rate"),
        (["--env.num", "4"], "unknown config field '--env.num'"),  # no silent prefix matching
    ],
)
def test_bad_values_and_typos_give_clear_errors(argv, needle, capsys):
    with pytest.raises(SystemExit) as e:
        cc.parse_args(Run(), argv)
    assert e.value.code == 2 and needle in capsys.readouterr().err


def test_help_lists_fields_with_comments_types_and_defaults(capsys):
    with pytest.raises(SystemExit):
        cc.parse_args(Run(), ["--help"], description="demo")
    out = " ".join(capsys.readouterr().out.split())
    for needle in ("--env.num_worlds", "parallel worlds", "default: 16", "npz file or 'bundled'",
                   "expert hidden layers", "ratio of the gate hidden size", "{adaptive,fixed}",
                   "default: 512,256", "train.actor options"):  # fmt: skip
        assert needle in out, needle


def test_dict_json_round_trip(tmp_path):
    cfg = cc.parse_args(Run(), ["--env.solver", "cg", "--train.actor.hidden_dims", "8,4"])
    d = cc.to_dict(cfg)
    assert d["env"]["solver"] == "cg" and d["train"]["actor"]["hidden_dims"] == [8, 4]
    json.dumps(d)  # JSON-able
    assert cc.from_dict(Run, d) == cfg
    assert cc.load_json(Run, cc.save_json(cfg, tmp_path / "c.json")) == cfg
    assert cc.from_dict(Run, {"env": {"num_worlds": 3}}).env == Env(num_worlds=3)  # partial dicts
    with pytest.raises(cc.ConfigError, match="did you mean env.num_worlds"):
        cc.from_dict(Run, {"env": {"num_wolds": 3}})
    assert cc.from_dict(Run, {"env": {"num_wolds": 3}}, strict=False) == Run()
    with pytest.raises(cc.ConfigError, match="env.solver"):
        cc.from_dict(Run, {"env": {"solver": "qr"}})


def test_apply_overrides():
    cfg = cc.apply_overrides(Run(), {"env.num_worlds": "8", "train.actor.gate_ratio": 0.25})
    assert cfg.env.num_worlds == 8 and cfg.train.actor.gate_ratio == 0.25
    assert cc.apply_overrides(Run(), {"env.missing": 1}, strict=False) == Run()
    with pytest.raises(cc.ConfigError, match="unknown config field 'env.missing'"):
        cc.apply_overrides(Run(), {"env.missing": 1})


def test_train_cli_presets_and_overrides(tmp_path):
    from fast_warp import train

    cpu = train.parse([])
    assert cpu.preset == "cpu" and cpu.env.num_worlds == 64 and cpu.train.actor.num_experts == 4
    gpu = train.parse(["--preset", "gpu", "--env.num_worlds", "1024", "--train.bf16"])
    assert gpu.env.num_worlds == 1024 and gpu.train.bf16 and gpu.train.actor.hidden_dims == (512, 256, 128)
    assert gpu.train.actor.num_experts == 12 and gpu.train.num_steps_per_env == 24
    path = cc.save_json(gpu, tmp_path / "config.json")
    assert cc.load_json(train.RunConfig, path) == gpu  # config.json of a run reads back exactly

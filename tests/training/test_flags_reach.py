"""Every flag of ``fast_warp.train`` reaches the object it names, or is refused (issue 20).

Walks the flags that ``config_cli`` builds from the train ``RunConfig``: each one gets a value other
than its default, and the test finds that value where it is used (the env's components, the rsl-rl
``train_cfg``, the code of ``train()``). A flag the code overwrites or never reads fails here.
"""

from __future__ import annotations

import inspect
import os
import re
import typing

import pytest

from fast_warp import config_cli as cc
from fast_warp import train
from fast_warp.assets import G1_XML
from fast_warp.kernels.observations import ACTOR_LAYOUTS, actor_layout, critic_layout, layout_dim
from fast_warp.sim.scene import CONTACT_PAIRS_YAML
from fast_warp.training.ppo import build_train_cfg

DEFAULT = train.default_config("cpu")
FLAGS = cc.flag_paths(DEFAULT)
COMPONENTS = ("sim", "rewards", "randomization", "noise", "sampler")
# Values for str fields (any other str is not a valid setting); every other type is perturbed generically.
STR_VALUES = {
    "env.backend": "newton",
    "env.motions": "bundled:lowq",
    "env.termination_protocol": "base_comparison",
    "env.rewards.balance_shape": "exp",
    "env.randomization.friction_mode": "static",
    "env.randomization.action_delay_ms": "0,20",  # multiples of the perturbed 4 ms timestep, <= 5 substeps
    "env.sim.scene.xml": os.path.relpath(G1_XML),  # the same model, a different (relative) path
    "env.sim.scene.contact_pairs": os.path.relpath(CONTACT_PAIRS_YAML),  # the same list, relative
    "env.device": "cpu",
    "train.device": "cpu",
    "train.torch_compile_mode": "default",
    "train.experiment_name": "other",
    "train.actor.activation": "relu",
    "train.critic.activation": "relu",
    "train.actor.gate_hidden_dim": "7",  # None (from the ratio) by default
    "train.critic.gate_hidden_dim": "7",
}


def leaf_types() -> dict[str, typing.Any]:
    return {leaf.path: leaf.tp for leaf in cc._leaves(DEFAULT)}


def _get(obj, path: str):
    for name in path.split("."):
        obj = getattr(obj, name)
    return obj


def _scaled(v):
    if isinstance(v, tuple):
        return tuple(_scaled(x) for x in v)
    if isinstance(v, bool):
        return not v
    if isinstance(v, int):
        return v + 1
    return round(v * 0.8, 6) if v else 0.01


def _flat(v) -> str:
    return ",".join(_flat(x) for x in v) if isinstance(v, tuple) else str(v).lower()


def other_value(path: str, tp) -> str:
    """Command-line text of a valid value different from the default."""
    default = _get(DEFAULT, path)
    if path in STR_VALUES:
        return STR_VALUES[path]
    if path == "train.actor.hidden_dims" or path == "train.critic.hidden_dims":
        return "64,32"
    choices = typing.get_args(tp) if typing.get_origin(tp) is typing.Literal else ()
    if choices:
        return str(next(c for c in choices if c != default))
    if default is None:
        raise AssertionError(f"{path}: add a value to STR_VALUES")
    if isinstance(tp, type) and tp is str:
        raise AssertionError(f"{path}: str field, add a valid non-default value to STR_VALUES")
    return _flat(_scaled(default))


def parse_one(path: str, text: str):
    return train.parse([f"--{path}={text}"])


# ----------------------------------------------------------------------------------- refusals
@pytest.mark.parametrize("path", sorted(cc.derived_fields(DEFAULT)))
def test_fields_with_another_home_are_refused_naming_it(path, capsys):
    sources = cc.derived_fields(DEFAULT)[path]
    with pytest.raises(SystemExit) as e:
        train.parse([f"--{path}", "1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert f"--{path} is not settable" in err and all(f"--{s}" in err for s in sources)
    with pytest.raises(cc.ConfigError, match="is not settable"):
        cc.apply_overrides(DEFAULT, {path: "1"})


def test_derived_fields_follow_their_source(tmp_path):
    cfg = train.parse(["--env.num_worlds", "5", "--env.com_aware", "false", "--env.seed", "9",
                       "--env.device", "cpu", "--env.sim.substeps", "5"])  # fmt: skip
    e = cfg.env
    assert (e.sim.num_worlds, e.sim.device, e.rewards.com_aware) == (5, "cpu", False)
    assert (e.sampler.seed, e.randomization.seed) == (9, 9)
    assert e.rewards.dt == pytest.approx(e.sim.scene.timestep * 5)
    assert cc.load_json(train.RunConfig, cc.save_json(cfg, tmp_path / "config.json")) == cfg  # as stored
    e.com_aware, e.num_worlds = True, 7  # edited in place: resolved() brings the nested copies along
    assert e.resolved().rewards.com_aware and e.resolved().sim.num_worlds == 7


def test_max_iterations_given_twice_differently_is_refused(capsys):
    with pytest.raises(SystemExit):
        train.check_args(train.parse(["--max_iterations", "3", "--train.max_iterations", "5"]))
    assert "--max_iterations 3" in capsys.readouterr().err
    train.check_args(train.parse(["--max_iterations", "3"]))  # the shortcut alone is fine


# ----------------------------------------------------------------------------------- train.* and run
TRAIN_READ_BY_TRAIN = {"train.seed", "train.device", "train.init_at_random_ep_len"}


@pytest.mark.parametrize("path", [p for p in FLAGS if p.startswith("train.")])
def test_train_flag_reaches_the_rsl_rl_config_or_train(path):
    cfg = parse_one(path, other_value(path, leaf_types()[path]))
    assert _get(cfg, path) != _get(DEFAULT, path)
    if path in TRAIN_READ_BY_TRAIN:
        assert re.search(rf"tc\.{path.split('.')[-1]}\b", inspect.getsource(train.train)), path
    else:
        assert build_train_cfg(cfg.train) != build_train_cfg(DEFAULT.train), f"--{path} changes nothing"


def test_run_flags_are_read_by_train():
    src = "".join(inspect.getsource(f) for f in (train.train, train.check_args, train.main))
    run_flags = [p for p in FLAGS if "." not in p and p != "preset"]
    assert run_flags and all(re.search(rf"\bcfg\.{p}\b", src) for p in run_flags)
    assert train.parse(["--preset", "gpu"]).env.num_worlds == 4096  # the preset picks the defaults


# ----------------------------------------------------------------------------------- env.*
# top-level env flags -> where the built env shows them
ENV_TARGETS = {
    "env.num_worlds": lambda env: (env.num_envs, env.sim.cfg.num_worlds),
    "env.device": lambda env: env.sim.cfg.device,
    "env.seed": lambda env: (env.sampler.cfg.seed, env.randomizer.cfg.seed, env.observer.seed),
    "env.motions": lambda env: sorted(env.motion_names()),
    "env.episode_length_s": lambda env: env.max_episode_length,
    # the rewards' CoM terms and the CoM observations (dropped by the w.o. CoM ablation)
    "env.com_aware": lambda env: (
        env.rewards.cfg.com_aware
        if bool(env.observer.com_obs) == env.rewards.cfg.com_aware
        and env.obs_critic.shape[1] == layout_dim(critic_layout(env.rewards.cfg.com_aware))
        else "CoM observations disagree with the rewards"
    ),
    "env.randomize": lambda env: env.cfg.randomize,  # read at every reset (TrackingEnv._reinit_worlds)
    "env.obs_noise": lambda env: env.cfg.obs_noise,  # read at every observation (TrackingEnv._observe)
    "env.termination_protocol": lambda env: env.terminations.cfg,
    "env.capture_graph": lambda env: env.cfg.capture_graph,  # CUDA only (the CPU runs eagerly)
    "env.fast_reset": lambda env: env.cfg.fast_reset,  # read at every reset (TrackingEnv._reset_masked)
    # the layout the observation kernel writes and the width of the buffer it writes into
    "env.actor_obs": lambda env: next(
        k
        for k in ACTOR_LAYOUTS
        if (v := actor_layout(k, env.cfg.com_aware)) == env.observer.actor_layout
        and env.obs_actor.shape[1] == layout_dim(v)
    ),
}
COMPONENT_OF = {"sim": "sim", "rewards": "rewards", "randomization": "randomizer", "noise": "observer",
                "sampler": "sampler"}  # fmt: skip
SEPARATE = {"env.backend", "env.motion_root"}  # tested below without building a full env


def _component_cfg(env, comp: str):
    obj = getattr(env, COMPONENT_OF[comp])
    return obj.noise_cfg if comp == "noise" else obj.cfg


def test_every_env_flag_has_a_target():
    for path in (p for p in FLAGS if p.startswith("env.")):
        parts = path.split(".")
        assert path in ENV_TARGETS or path in SEPARATE or parts[1] in COMPONENTS, path


def test_env_backend_reaches_make_sim(monkeypatch):
    from fast_warp.env import tracking

    class Built(Exception):
        pass

    seen = {}

    def fake_make_sim(sim_cfg, backend):
        seen.update(sim=sim_cfg, backend=backend)
        raise Built

    monkeypatch.setattr(tracking, "make_sim", fake_make_sim)
    cfg = parse_one("env.backend", "newton").env
    with pytest.raises(Built):
        tracking.TrackingEnv(cfg)
    assert seen["backend"] == "newton" and seen["sim"] == cfg.sim
    assert parse_one("env.motion_root", "/data").env.motion_root == "/data"  # read by load_motions


def test_motion_root_without_a_corpus_is_refused(capsys):
    with pytest.raises(SystemExit):
        train.check_args(parse_one("env.motion_root", "/data"))
    assert "--env.motion_root is only read for a corpus" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # allowed with a corpus, but /data holds none of its sources
        train.check_args(train.parse(["--env.motions", "corpus:g1moves_train", "--env.motion_root", "/data"]))
    err = capsys.readouterr().err
    assert "only read for a corpus" not in err and "sources[0] 'g1moves': no clips at /data/g1moves" in err


def test_contact_pairs_without_corpus_collisions_is_refused(tmp_path, capsys):
    other = str(tmp_path / "pairs.yaml")
    with pytest.raises(SystemExit):
        train.check_args(parse_one("env.sim.scene.contact_pairs", other))
    assert "--env.sim.scene.contact_pairs is only read with" in capsys.readouterr().err
    train.check_args(
        train.parse(["--env.sim.scene.collisions", "corpus", "--env.sim.scene.contact_pairs", other])
    )
    train.check_args(parse_one("env.sim.scene.contact_pairs", STR_VALUES["env.sim.scene.contact_pairs"]))


@pytest.mark.slow
def test_every_env_flag_reaches_the_built_env():
    """One tiny CPU env with every env flag changed at once; each value is found in the env."""
    from fast_warp.env import TrackingEnv
    from fast_warp.kernels.terminations import TerminationConfig
    from fast_warp.motions.sets import load_motions

    types = leaf_types()
    paths = [p for p in FLAGS if p.startswith("env.") and p not in SEPARATE]
    values = {p: other_value(p, types[p]) for p in paths}
    values["env.num_worlds"] = "3"
    values["env.episode_length_s"] = "5.0"
    # randomize false: per_world_model false needs it (randomisation writes per-world model fields)
    cfg = train.parse([f"--{p}={v}" for p, v in values.items()])
    assert cfg.env.randomize is False and cfg.env.sim.per_world_model is False
    env = TrackingEnv(cfg.env)
    ref = cfg.env  # TrackingEnv resolves a copy: cfg is what each target must show
    for path in paths:
        parts = path.split(".")
        if path in ENV_TARGETS:
            want = {
                "env.num_worlds": (3, 3),
                "env.seed": (ref.seed,) * 3,
                "env.motions": sorted(m.name for m in load_motions("bundled:lowq")),
                "env.episode_length_s": round(5.0 / env.dt),
                "env.termination_protocol": TerminationConfig.from_protocol(ref.termination_protocol),
            }.get(path, _get(cfg, path))
            assert ENV_TARGETS[path](env) == want, path
        else:
            got = _get(_component_cfg(env, parts[1]), ".".join(parts[2:]))
            assert got == _get(cfg, path) != _get(DEFAULT, path), path
    assert env.rewards.cfg.dt == pytest.approx(env.dt) and env.randomizer.cfg.pushes is False
    assert env.sim.mjm.opt.timestep == pytest.approx(ref.sim.scene.timestep)


def test_cuda_graph_update_is_refused_before_the_env_where_it_cannot_act(capsys, monkeypatch):
    """On this CPU, with rsl-rl's update, or with torch.compile: refused by check_args (no run folder yet)."""
    argv = ["--train.cuda_graph_update", "true", "--env.device", "cpu"]
    with pytest.raises(SystemExit):
        train.check_args(train.parse(argv + ["--train.sync_free_update", "false",
                                             "--train.torch_compile_mode", "default"]))  # fmt: skip
    err = capsys.readouterr().err
    assert "--train.cuda_graph_update: needs a CUDA device, not 'cpu'" in err
    assert "needs the sync-free update (train.sync_free_update true" in err
    assert "--train.cuda_graph_update: excludes train.torch_compile_mode" in err
    assert train._graph_update_conflicts(
        train.parse(["--train.cuda_graph_update", "true", "--env.device", "gpu"])
    ) == [
        "--train.cuda_graph_update: needs a CUDA device, not 'gpu'"
    ]  # not a device name: the same refusal, no traceback
    cuda = ["--train.cuda_graph_update", "true", "--env.device", "cuda:0", "--train.bf16", "true"]
    assert train._graph_update_conflicts(train.parse(cuda)) == []  # what the GPU runs take
    monkeypatch.setenv("WORLD_SIZE", "2")  # under torchrun
    assert train._graph_update_conflicts(train.parse(cuda)) == [
        "--train.cuda_graph_update: one GPU only (the gradient all-reduce is not captured), "
        "not several processes (torchrun)"
    ]

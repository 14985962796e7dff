"""fast_warp.eval builds its env from the checkpoint's stored env config (issue 20)."""

from __future__ import annotations

import pytest

from fast_warp.config_cli import to_dict
from fast_warp.env.config import EnvConfig
from fast_warp.eval.__main__ import env_config_of, parse
from fast_warp.training.checkpoint import save_checkpoint


def _checkpoint(tmp_path, **env):
    state = {"actor_state_dict": {}, "critic_state_dict": {}, "optimizer_state_dict": {}}
    cfg = {"env": to_dict(EnvConfig(**env))}
    return str(save_checkpoint(tmp_path / "m.pt", state, config=cfg, obs_layouts=None, obs_dims={}))


def test_env_config_comes_from_the_checkpoint(tmp_path):
    path = _checkpoint(tmp_path, com_aware=False, backend="newton")
    cfg = env_config_of(parse(["--policy", path]))
    assert cfg.com_aware is False and cfg.rewards.com_aware is False and cfg.backend == "newton"
    assert env_config_of(parse(["--policy", path, "--backend", "mujoco_warp"])).backend == "mujoco_warp"
    assert env_config_of(parse(["--policy", path, "--no-com-aware"])).com_aware is False  # agrees: fine


@pytest.mark.parametrize("policy", ["checkpoint", "no_config", "onnx"])
def test_no_com_aware_contradicting_the_policy_is_refused(tmp_path, capsys, policy, full_onnx):
    state = {"actor_state_dict": {}, "critic_state_dict": {}, "optimizer_state_dict": {}}
    if policy == "checkpoint":
        path = _checkpoint(tmp_path, com_aware=True)
    elif policy == "no_config":
        path = str(save_checkpoint(tmp_path / "bare.pt", state, config={}, obs_layouts=None, obs_dims={}))
    else:
        path = str(full_onnx)
    with pytest.raises(SystemExit) as e:
        env_config_of(parse(["--policy", path, "--no-com-aware"]))
    assert e.value.code == 2
    assert "--no-com-aware" in capsys.readouterr().err


def test_no_com_aware_agrees_with_a_w_o_com_export(robot_nocom_onnx):
    """An ONNX export without the CoM terms: its env is built without them, with or without the flag."""
    for extra in ([], ["--no-com-aware"]):
        cfg = env_config_of(parse(["--policy", str(robot_nocom_onnx), *extra]))
        assert cfg.com_aware is False and cfg.actor_obs == "robot"


def test_world_count_spellings(capsys):
    assert parse(["--policy", "x.pt", "--num_worlds", "8"]).num_worlds == 8
    assert parse(["--policy", "x.pt", "--num-worlds", "6"]).num_worlds == 6  # old spelling, with a note
    assert "--num-worlds is deprecated; use --num_worlds" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse(["--policy", "x.pt", "--num_worlds", "0"])
    with pytest.raises(SystemExit):
        parse(["--policy", "x.pt", "--motion-root", "/data"])  # bundled motions read no root


def test_sim_overrides_reach_the_env_config(tmp_path, capsys):
    path = _checkpoint(tmp_path)
    args = parse(["--policy", path, "--sim", "scene.collisions=corpus", "--sim", "scene.iterations=5",
                  "--sim", "substeps=2", "--sim", "scene.timestep=0.01"])  # fmt: skip
    cfg = env_config_of(args)
    assert (cfg.sim.scene.collisions, cfg.sim.scene.iterations, cfg.sim.substeps) == ("corpus", 5, 2)
    assert cfg.rewards.dt == pytest.approx(0.02)  # derived fields follow
    assert env_config_of(parse(["--policy", path])).sim.scene.collisions == "full"  # the checkpoint's
    assert env_config_of(parse(["--policy", path, "--sim", "deterministic=true"])).sim.deterministic is True


def test_a_timestep_typed_to_six_digits_keeps_the_policy_step(tmp_path, capsys):
    """3 substeps of 0.00666667 s (what the refusal message prints for 0.02/3) are the 50 Hz policy step."""
    args = parse(
        ["--policy", _checkpoint(tmp_path), "--sim", "substeps=3", "--sim", "scene.timestep=0.00666667"]
    )
    assert env_config_of(args).sim.substeps == 3


def test_old_checkpoint_self_collisions_is_read(tmp_path):
    state = {"actor_state_dict": {}, "critic_state_dict": {}, "optimizer_state_dict": {}}
    env = to_dict(EnvConfig())
    scene = env["sim"]["scene"]
    del scene["collisions"], scene["contact_pairs"]
    scene["self_collisions"] = False  # as earlier versions stored it
    path = save_checkpoint(tmp_path / "old.pt", state, config={"env": env}, obs_layouts=None, obs_dims={})
    assert env_config_of(parse(["--policy", str(path)])).sim.scene.collisions == "floor"


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--sim", "substeps=2"], "policy step"),  # a different control rate, not a physics setting
        (["--sim", "scene.collisons=floor"], "did you mean"),
        (["--sim", "scene.collisions=some"], "not one of"),
        (["--sim", "num_worlds=3"], "not settable"),  # derived: --num_worlds
        (["--backend", "newton", "--sim", "scene.collisions=floor"], "runs only 'full'"),  # one line
    ],
)
def test_bad_sim_overrides_are_refused(tmp_path, capsys, argv, msg):
    with pytest.raises(SystemExit) as e:
        env_config_of(parse(["--policy", _checkpoint(tmp_path), *argv]))
    assert e.value.code == 2 and msg in capsys.readouterr().err


def test_sim_override_syntax_and_cpu_backend(capsys):
    with pytest.raises(SystemExit):
        parse(["--policy", "x.pt", "--sim", "scene.collisions"])
    assert "FIELD=VALUE" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        parse(["--policy", "x.onnx", "--backend", "mujoco", "--sim", "scene.collisions=floor"])
    assert "--sim" in capsys.readouterr().err


def test_checkpoint_of_another_actor_width_is_refused_by_name(tmp_path):
    """A w.o. CoM checkpoint from before the CoM observations were dropped (187 columns) against
    today's w.o. CoM env (181): refused before any weight is loaded, naming both widths."""
    import torch
    from tensordict import TensorDict

    from fast_warp.eval.policies import checkpoint_actor
    from fast_warp.kernels.observations import ACTOR_LAYOUT, layout_to_json

    state = {"actor_state_dict": {}, "critic_state_dict": {}, "optimizer_state_dict": {}}
    cfg = {"env": to_dict(EnvConfig(com_aware=False))}
    layouts = {"policy": layout_to_json(ACTOR_LAYOUT)}
    path = save_checkpoint(tmp_path / "old.pt", state, config=cfg, obs_layouts=layouts, obs_dims={})
    obs = TensorDict({"policy": torch.zeros(2, 181), "critic": torch.zeros(2, 353)}, [2])
    with pytest.raises(ValueError, match=r"trained on 187-column actor observations, this env builds 181"):
        checkpoint_actor(path, obs, 29, torch.device("cpu"))

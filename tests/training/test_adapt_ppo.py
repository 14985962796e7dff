"""AdaptPPO on synthetic rollouts: faithful to rsl-rl's PPO, logs the FAST terms, frozen base, learns."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from rsl_rl.models import MLPModel
from rsl_rl.storage import RolloutStorage
from tensordict import TensorDict

from fast_warp.training.adapt_ppo import EXTRA_VARIANTS, RETAIN_COEFS, VARIANTS, AdaptConfig, AdaptPPO
from fast_warp.training.checkpoint import save_checkpoint
from fast_warp.training.config import OBS_GROUPS as GROUPS
from fast_warp.training.moe import MoEModel
from fast_warp.training.parseval import hidden_linears, parseval_penalty
from fast_warp.training.ppo import FastPPO
from fast_warp.training.residual import ResidualModel, gaussian_kl

N, T, D, A = 32, 8, 24, 6
GAUSS = {"class_name": "rsl_rl.modules.distribution:GaussianDistribution", "init_std": 0.5}
BASE_CFG = {
    "class_name": "fast_warp.training.moe:MoEModel",
    "hidden_dims": [32, 16],
    "num_experts": 2,
    "obs_normalization": True,
    "distribution_cfg": GAUSS,
}
OFFSET = 0.4  # the synthetic task: the best action is the base mean + OFFSET on every joint


def obs_batch(g: torch.Generator, n: int = N) -> TensorDict:
    x = torch.randn(n, D, generator=g)
    return TensorDict({"policy": x, "critic": x}, batch_size=[n])


@pytest.fixture(scope="module")
def base_ckpt(tmp_path_factory) -> str:
    torch.manual_seed(0)
    obs = obs_batch(torch.Generator().manual_seed(0), 256)
    base = MoEModel(obs, GROUPS, "actor", A, **{k: v for k, v in BASE_CFG.items() if k != "class_name"})
    base.update_normalization(obs)
    path = tmp_path_factory.mktemp("base") / "base.pt"
    state = {"actor_state_dict": base.state_dict(), "critic_state_dict": {}, "optimizer_state_dict": {}}
    save_checkpoint(path, state, config={}, obs_layouts=None, obs_dims={"actor": D, "critic": D})
    return str(path)


def make_alg(base_ckpt: str, cls=AdaptPPO, seed: int = 1, actor_kw: dict | None = None, **coefs) -> AdaptPPO:
    torch.manual_seed(seed)
    obs = obs_batch(torch.Generator().manual_seed(0))
    actor = ResidualModel(
        obs, GROUPS, "actor", A, BASE_CFG, base_ckpt, hidden_dims=(64, 32, 16), **(actor_kw or {})
    )
    critic = MLPModel(obs, GROUPS, "critic", 1, hidden_dims=(32, 32), obs_normalization=True)
    storage = RolloutStorage("rl", N, T, obs, [A], "cpu")
    return cls(actor, critic, storage, num_learning_epochs=2, num_mini_batches=2, device="cpu", **coefs)


def task_reward(alg, obs: TensorDict, actions: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        target = alg._raw_actor.base(obs) + OFFSET
    return -(actions - target).square().mean(-1)


def collect(alg, g: torch.Generator) -> None:
    """One synthetic rollout through the algorithm's own act/process_env_step, as the runner does."""
    obs = obs_batch(g)
    with torch.inference_mode():
        for _ in range(T):
            actions = alg.act(obs)
            rewards = task_reward(alg, obs, actions)
            obs = obs_batch(g)
            dones = (torch.rand(N, generator=g) < 0.1).float()
            alg.process_env_step(obs, rewards, dones, {})
        alg.compute_returns(obs)


def deterministic_task_loss(alg, g: torch.Generator) -> float:
    obs = obs_batch(g, 512)
    with torch.no_grad():
        return -task_reward(alg, obs, alg._raw_actor(obs)).mean().item()


def test_adaptation_config_variants():
    assert VARIANTS == ("frozen", "scratch", "finetune", "residual", "parseval", "kl", "fast")
    coefs = {v: AdaptConfig(variant=v).coefs() for v in VARIANTS}
    assert coefs["fast"] == (1e-7, 1e-4) and coefs["residual"] == (0.0, 0.0)  # PAPER_COEFS
    assert coefs["parseval"] == (1e-7, 0.0) and coefs["kl"] == (0.0, 1e-4)
    assert AdaptConfig(variant="fast", **RETAIN_COEFS).coefs() == (1e-7, 0.1)
    assert [v for v in VARIANTS if AdaptConfig(variant=v).is_residual] == [
        "residual",
        "parseval",
        "kl",
        "fast",
    ]
    with pytest.raises(ValueError):
        AdaptConfig(variant="bogus").coefs()
    # the extra variant: the unregularised residual, √s-orthogonal init; not one of the paper's seven
    assert EXTRA_VARIANTS == ("residual_orth",) and "residual_orth" not in VARIANTS
    assert AdaptConfig(variant="residual_orth").coefs() == (0.0, 0.0)
    assert AdaptConfig(variant="residual_orth").is_residual


def test_init_and_std_mode_options():
    """Fair ablations: standard init without Parseval, √s-orthogonal with it; an explicit init overrides."""
    auto = {v: AdaptConfig(variant=v).init() for v in ("residual", "kl", "parseval", "fast", "residual_orth")}
    assert auto == {"residual": "standard", "kl": "standard", "parseval": "orthogonal",
                    "fast": "orthogonal", "residual_orth": "orthogonal"}  # fmt: skip
    for init in ("orthogonal", "standard"):
        assert {AdaptConfig(variant=v, residual_init=init).init() for v in ("residual", "fast")} == {init}
    with pytest.raises(ValueError, match="contradicts"):
        AdaptConfig(variant="residual_orth", residual_init="standard").init()
    assert AdaptConfig().std_mode == "base"
    with pytest.raises(ValueError, match="std_mode"):
        AdaptConfig(std_mode="bogus")
    with pytest.raises(ValueError, match="residual_init"):
        AdaptConfig(residual_init="bogus")


@pytest.mark.parametrize("init", ["orthogonal", "standard"])
def test_residual_actor_starts_as_exactly_the_base(base_ckpt, init):
    """Zero last layer: before training the adapted actor's action is the base's, bit for bit. This is
    why --eval_interval reuses the base row as a residual variant's iteration-0 point."""
    obs = obs_batch(torch.Generator().manual_seed(3), 256)
    torch.manual_seed(0)
    actor = ResidualModel(obs, GROUPS, "actor", A, BASE_CFG, base_ckpt, hidden_dims=(64, 32, 16), init=init)
    base = MoEModel(obs, GROUPS, "actor", A, **{k: v for k, v in BASE_CFG.items() if k != "class_name"})
    base.load_state_dict(torch.load(base_ckpt, weights_only=False)["actor_state_dict"])
    actor.eval(), base.eval()
    with torch.no_grad():
        assert torch.equal(actor(obs), base(obs))
        assert torch.count_nonzero(actor.residual_mean) == 0


def test_terms_need_a_residual_actor():
    obs = obs_batch(torch.Generator().manual_seed(0))
    actor = MLPModel(obs, GROUPS, "actor", A, hidden_dims=(8,), distribution_cfg=GAUSS)
    critic = MLPModel(obs, GROUPS, "critic", 1, hidden_dims=(8,))
    with pytest.raises(TypeError):
        AdaptPPO(actor, critic, RolloutStorage("rl", N, T, obs, [A], "cpu"), kl_coef=1e-4)


def test_matches_rsl_rl_update_when_terms_are_off(base_ckpt):
    """λ_p = λ_k = 0 ⇒ the re-implemented update is rsl-rl's PPO.update, bit for bit; λ > 0 changes it."""
    ours = make_alg(base_ckpt)
    collect(ours, torch.Generator().manual_seed(2))
    ref = make_alg(base_ckpt, cls=FastPPO)  # FastPPO.update = rsl-rl PPO.update + statistics
    ref.storage = copy.deepcopy(ours.storage)
    reg = make_alg(base_ckpt, parseval_coef=1e-2, kl_coef=10.0)
    reg.storage = copy.deepcopy(ours.storage)
    losses = {}
    for name, alg in (("ours", ours), ("ref", ref), ("reg", reg)):
        torch.manual_seed(3)  # same minibatch permutation
        losses[name] = alg.update()
    for key in ("value", "surrogate", "entropy"):
        assert losses["ours"][key] == losses["ref"][key], key
    assert ours.learning_rate == ref.learning_rate
    params = {name: torch.cat([p.detach().flatten() for p in alg.actor.parameters()]) for name, alg in
              (("ours", ours), ("ref", ref), ("reg", reg))}  # fmt: skip
    assert torch.equal(params["ours"], params["ref"])
    assert not torch.equal(params["ours"], params["reg"])


def test_loss_terms_equal_closed_form(base_ckpt):
    alg = make_alg(base_ckpt, parseval_coef=1e-3, kl_coef=0.5)
    actor = alg._raw_actor
    with torch.no_grad():
        actor.mlp[-1].weight.normal_(0.0, 0.1)
        actor.distribution.std_param.mul_(1.2)
        hidden_linears(actor.mlp)[0].weight.mul_(1.1)
    obs = obs_batch(torch.Generator().manual_seed(4))
    actor(obs, stochastic_output=True)
    extra, terms = alg.adaptation_loss()
    kl = gaussian_kl(
        actor.output_mean, actor.output_std, actor.base(obs), actor.base_std().expand(N, A)
    ).mean()
    parseval = parseval_penalty(actor.mlp, 2.0)
    assert terms["kl_to_base"].item() == pytest.approx(kl.item(), rel=1e-5)
    assert terms["parseval_loss"].item() == pytest.approx(parseval.item(), rel=1e-6)
    assert terms["parseval_loss"].item() > 1.0 and terms["kl_to_base"].item() > 1e-3
    assert extra.item() == pytest.approx(1e-3 * parseval.item() + 0.5 * kl.item(), rel=1e-5)
    assert terms["residual_norm"].item() == pytest.approx(actor.residual_mean.norm(dim=-1).mean().item())


def test_adaptation_loop_learns_logs_and_keeps_base(base_ckpt):
    alg = make_alg(base_ckpt, parseval_coef=1e-7, kl_coef=1e-4)
    alg.train_mode()
    base_before = {k: v.clone() for k, v in alg._raw_actor.base.state_dict().items()}
    critic_before = [p.clone() for p in alg.critic.parameters()]
    g_eval = torch.Generator().manual_seed(5)
    loss_before = deterministic_task_loss(alg, g_eval)
    g = torch.Generator().manual_seed(6)
    history = []
    for _ in range(25):
        collect(alg, g)
        history.append(alg.update())
    g_eval = torch.Generator().manual_seed(5)
    loss_after = deterministic_task_loss(alg, g_eval)
    assert loss_after < 0.5 * loss_before, (loss_before, loss_after)
    for key in ("parseval_loss", "kl_to_base", "residual_norm", "value", "surrogate", "entropy"):
        assert key in history[-1]
    assert history[-1]["residual_norm"] > history[0]["residual_norm"]
    assert history[-1]["kl_to_base"] > 0.0
    # the base is bit-identical (weights, normaliser, std); critic and residual moved
    assert not alg._raw_actor.base.training
    for k, v in alg._raw_actor.base.state_dict().items():
        assert torch.equal(v, base_before[k]), k
    assert any(not torch.equal(a, b) for a, b in zip(critic_before, alg.critic.parameters(), strict=True))
    assert "kl" in alg.last_stats  # FastPPO's post-update statistics still flow to the runner's logger


def test_kl_reduction_is_sample_mean_of_dim_sum(base_ckpt):
    """λ_k multiplies the mean over minibatch samples of the per-sample KL summed over action dims (float64
    numpy by hand, independent of gaussian_kl)."""
    alg = make_alg(base_ckpt, kl_coef=0.5, actor_kw={"std_mode": "learned"})
    actor = alg._raw_actor
    with torch.no_grad():
        actor.mlp[-1].bias.normal_(0.0, 0.3)
        actor.distribution.std_param.mul_(0.8)
    actor(obs_batch(torch.Generator().manual_seed(9)), stochastic_output=True)
    extra, terms = alg.adaptation_loss()
    mu, mu_b = actor.output_mean.detach().double().numpy(), actor.base_mean.double().numpy()
    sig, sig_b = actor.output_std.detach().double().numpy(), actor.base_std().double().numpy()
    per_dim = np.log(sig_b / sig) + (sig**2 + (mu - mu_b) ** 2) / (2 * sig_b**2) - 0.5
    assert per_dim.shape == (N, A)
    assert terms["kl_to_base"].item() == pytest.approx(per_dim.sum(axis=1).mean(), rel=1e-5)
    assert extra.item() == pytest.approx(0.5 * per_dim.sum(axis=1).mean(), rel=1e-5)


@pytest.mark.parametrize("std_mode", ["base", "shared", "learned"])
def test_std_mode_in_updates(base_ckpt, std_mode):
    """ "base": the std never gets a gradient or changes, the entropy stays constant; otherwise it trains."""
    alg = make_alg(base_ckpt, parseval_coef=1e-3, kl_coef=1.0, actor_kw={"std_mode": std_mode})
    alg.learning_rate = 1e-2
    for group in alg.optimizer.param_groups:
        group["lr"] = 1e-2
    std = alg._raw_actor.distribution.std_param
    before = std.detach().clone()
    g = torch.Generator().manual_seed(8)
    entropies = []
    for _ in range(3):
        collect(alg, g)
        entropies.append(alg.update()["entropy"])
    if std_mode == "base":
        assert std.grad is None and torch.equal(std.detach(), before)
        assert torch.equal(std.detach(), alg._raw_actor.base_std().detach())
        assert entropies[0] == entropies[1] == entropies[2]
    else:
        assert not torch.equal(std.detach(), before)
        assert entropies[0] != entropies[2]


def test_gradient_norms_logged(base_ckpt):
    """Per-term gradient norms on the first minibatch: zero for a switched-off term, λ-proportional."""
    out = {}
    for name, coefs in {"off": {}, "kl": {"kl_coef": 1.0}, "kl10": {"kl_coef": 10.0}}.items():
        alg = make_alg(base_ckpt, log_grad_norms=True, actor_kw={"std_mode": "learned"}, **coefs)
        with torch.no_grad():
            alg._raw_actor.mlp[-1].bias.normal_(0.0, 0.3)  # π ≠ π_b so the KL has a gradient
        collect(alg, torch.Generator().manual_seed(10))
        torch.manual_seed(3)
        out[name] = alg.update()
    for stats in out.values():
        assert stats["grad_norm_ppo"] > 0 and np.isfinite(stats["grad_norm_ppo"])
    assert out["off"]["grad_norm_kl"] == 0.0 and out["off"]["grad_norm_parseval"] == 0.0
    assert out["kl"]["grad_norm_kl"] > 0
    assert out["kl10"]["grad_norm_kl"] == pytest.approx(10 * out["kl"]["grad_norm_kl"], rel=1e-4)
    assert out["kl"]["grad_norm_ppo"] == out["kl10"]["grad_norm_ppo"]  # same first minibatch
    # measuring does not change the update
    ref = make_alg(base_ckpt, actor_kw={"std_mode": "learned"}, kl_coef=1.0)
    with torch.no_grad():
        ref._raw_actor.mlp[-1].bias.normal_(0.0, 0.3)
    collect(ref, torch.Generator().manual_seed(10))
    torch.manual_seed(3)
    assert ref.update()["surrogate"] == out["kl"]["surrogate"]


def test_kl_anchor_limits_drift_and_parseval_restores_orthogonality(base_ckpt):
    runs = {}
    for name, coefs in {"free": {}, "anchored": {"kl_coef": 5.0, "parseval_coef": 1e-2}}.items():
        alg = make_alg(base_ckpt, **coefs)
        with torch.no_grad():
            for m in hidden_linears(alg._raw_actor.mlp):
                m.weight.mul_(1.2)  # start away from Parseval
        start = parseval_penalty(alg._raw_actor.mlp, 2.0).item()
        g = torch.Generator().manual_seed(7)
        for _ in range(8):
            collect(alg, g)
            out = alg.update()
        runs[name] = (start, parseval_penalty(alg._raw_actor.mlp, 2.0).item(), out["residual_norm"])
    assert runs["anchored"][1] < 0.5 * runs["anchored"][0]
    assert runs["anchored"][1] < runs["free"][1]
    assert runs["anchored"][2] < runs["free"][2]


def test_variant_train_cfgs():
    from fast_warp.adapt import variant_train_cfg
    from fast_warp.training.ppo import train_preset

    train = train_preset("cpu")
    for variant in VARIANTS[1:] + EXTRA_VARIANTS:
        adapt = AdaptConfig(variant=variant, budget=3)
        cfg = variant_train_cfg(train, adapt, "base.pt")
        alg = cfg["algorithm"]
        assert alg["class_name"] == "fast_warp.training.adapt_ppo:AdaptPPO"
        assert (alg["parseval_coef"], alg["kl_coef"]) == adapt.coefs()
        if adapt.is_residual:
            assert cfg["actor"]["class_name"] == "fast_warp.training.residual:ResidualModel"
            assert cfg["actor"]["base_checkpoint"] == "base.pt"
            assert cfg["actor"]["base_cfg"]["class_name"] == "fast_warp.training.moe:MoEModel"
            # the residual copies the base's distribution: sampling without a host read
            dist = cfg["actor"]["base_cfg"]["distribution_cfg"]["class_name"]
            assert dist == "fast_warp.training.distribution:GaussianDistribution"
            assert cfg["actor"]["hidden_dims"] == [512, 256, 128]
            assert cfg["actor"]["std_mode"] == "base" and cfg["actor"]["init"] == adapt.init()
            assert alg["log_grad_norms"] is True
        else:
            assert cfg["actor"]["class_name"] == "fast_warp.training.moe:MoEModel"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--variant", "residual", "--sweep", "kl_coef=1e-3"], "do not use kl_coef"),
        (["--variant", "fast", "--sweep", "kl=1e-3", "--kl_coef", "0.1"], "the sweep sets kl_coef"),
        (["--variant", "fast", "--sweep", "lr=1e-3"], "FIELD one of"),
        (["--variant", "fast", "--sweep", "kl=1e-3,x"], "could not convert"),
        (["--variant", "fast", "--sweep", "kl=1e-3,1e-3"], "distinct"),
        (["--variant", "fast", "--sweep", "std_mode=base,bogus"], "one of"),
        (["--variant", "finetune", "--std_mode", "learned"], "--std_mode acts on the residual variants"),
        (["--variant", "scratch", "--residual_init", "standard"], "--residual_init acts on"),
        (["--variant", "residual_orth", "--residual_init", "standard"], "contradicts"),
        (["--variant", "fast", "--seeds", "1,1"], "distinct"),
        (["--variant", "fast", "--coefficients", "bogus"], "--coefficients 'bogus'"),
        (["--variant", "fastt"], "--variant 'fastt': expected all or a comma list"),
    ],
)
def test_cli_refuses_flags_that_would_not_take_effect(tmp_path, argv, message):
    """Checked before any env or checkpoint work (fast); every new flag acts or is refused."""
    from fast_warp import adapt

    with pytest.raises(SystemExit, match=message) as refusal:
        adapt.main([*argv, "--out", str(tmp_path / "x"), "--base", str(tmp_path / "missing.pt")])
    assert refusal.value.code == 2  # argparse's code for bad input, with its "prog: error:" line


def test_motion_root_is_this_machines(tmp_path, monkeypatch):
    """--motion_root; else $FAST_WARP_MOTIONS if it exists; else the base run's folder if it exists here
    (the shipped base stores its training machine's); else $FAST_WARP_MOTIONS as given."""
    from fast_warp import adapt
    from fast_warp.env.config import EnvConfig

    here = tmp_path / "here"
    here.mkdir()
    monkeypatch.delenv("FAST_WARP_MOTIONS", raising=False)
    run = adapt.AdaptRun()
    assert adapt.adapt_env_config(EnvConfig(motion_root=str(tmp_path / "gone")), run).motion_root is None
    assert adapt.adapt_env_config(EnvConfig(motion_root=str(here)), run).motion_root == str(here)
    monkeypatch.setenv("FAST_WARP_MOTIONS", str(tmp_path / "stale"))  # a folder gone: the stored one wins
    assert adapt.adapt_env_config(EnvConfig(motion_root=str(here)), run).motion_root == str(here)
    assert adapt.adapt_env_config(EnvConfig(), run).motion_root == str(tmp_path / "stale")  # named in errors
    monkeypatch.setenv("FAST_WARP_MOTIONS", str(tmp_path))
    assert adapt.adapt_env_config(EnvConfig(motion_root=str(here)), run).motion_root == str(tmp_path)
    flag = adapt.AdaptRun(motion_root="/elsewhere")
    assert adapt.adapt_env_config(EnvConfig(motion_root=str(here)), flag).motion_root == "/elsewhere"


def test_a_missing_motion_source_is_one_line_before_any_env(tmp_path, capsys):
    from fast_warp import adapt

    with pytest.raises(SystemExit) as exit_info:
        adapt.main(["--motions", "corpus:g1moves_m", "--motion_root", str(tmp_path),
                    "--out", str(tmp_path / "x")])  # fmt: skip
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "python -m fast_warp.adapt: error:" in err and "no clips at" in err
    assert "adapt --motion_root" in err
    assert "Traceback" not in err and not (tmp_path / "x").exists()


def test_sweep_helpers():
    from fast_warp import adapt, adapt_report

    args = adapt.AdaptRun()
    assert adapt.parse_sweep("kl=1e-4,1e-3,10", ("kl", "fast"), args) == ("kl_coef", [1e-4, 1e-3, 10.0])
    assert adapt.parse_sweep("parseval_coef=1e-7", ("fast",), args) == ("parseval_coef", [1e-7])
    assert adapt.parse_sweep(None, ("fast",), args) == (None, [None])
    assert adapt.parse_variants("all,residual_orth") == (*VARIANTS, "residual_orth")
    assert adapt.resolved_coefs(args) == {"parseval_coef": 1e-7, "kl_coef": 1e-4}  # the paper's, the default
    assert adapt.resolved_coefs(adapt.AdaptRun(parseval_coef=0.5)) == {"parseval_coef": 0.5, "kl_coef": 1e-4}
    retain = adapt.AdaptRun(coefficients="retain")
    assert adapt.resolved_coefs(retain) == {"parseval_coef": 1e-7, "kl_coef": 0.1}
    assert adapt.resolved_coefs(adapt.AdaptRun(coefficients="retain", kl_coef=0.5))["kl_coef"] == 0.5
    with pytest.raises(SystemExit, match="'measured' is now called 'retain'"):
        adapt.resolved_coefs(adapt.AdaptRun(coefficients="measured"))
    assert adapt_report.run_name("kl", "kl_coef", 0.01, 2) == "kl_kl_coef=0.01_s2"
    order = [
        ("base (before)", None, None),
        ("kl", 0.001, 0),
        ("kl", 0.1, 0),
        ("kl", 0.1, 1),
        ("fast", 1.0, 0),
    ]
    shuffled = [order[i] for i in (4, 3, 2, 1, 0)]
    rows = [{"variant": v, "setting": x, "seed": s} for v, x, s in shuffled]
    rows = sorted(rows, key=adapt_report.row_order)
    assert [(r["variant"], r["setting"], r["seed"]) for r in rows] == order


def test_end_to_end_adaptation_16_worlds(tmp_path, monkeypatch):
    """Pretrained-format base -> `python -m fast_warp.adapt` (FAST, 16 worlds, 2 iterations) -> checks."""
    import json

    from fast_warp import adapt
    from fast_warp.config_cli import to_dict
    from fast_warp.env import EnvConfig, TrackingEnv
    from fast_warp.training.ppo import FastRunner, build_train_cfg, train_preset

    torch.manual_seed(0)
    train, env_cfg = train_preset("cpu"), EnvConfig(num_worlds=16, device="cpu")
    env = TrackingEnv(env_cfg)
    runner = FastRunner(
        env, build_train_cfg(train), None, "cpu", {"train": to_dict(train), "env": to_dict(env_cfg)}
    )
    base_path = tmp_path / "base.pt"
    runner.save(str(base_path))
    out = tmp_path / "adapt"
    args = ["--base", str(base_path), "--budget", "2", "--num_worlds", "16", "--eval_worlds", "16"]
    adapt.main(args + ["--eval_steps", "30", "--out", str(out), "--residual_hidden_dims", "64,32,16"])

    rows = json.loads((out / "results.json").read_text())["rows"]
    assert [r["variant"] for r in rows] == ["base (before)", "fast"]
    assert [r["seed"] for r in rows] == [None, 0] and rows[1]["run"] == "fast_s0"
    for r in rows:  # fast_warp.eval's batched evaluator: one world per clip, its first 30 steps
        for split, label in (("target", "target lowq"), ("source", "source stable")):
            res = r[split]
            assert res["motion_set"] == label
            assert res["num_motions"] == 13 and res["protocol"] == "train"
            assert res["frames_total"] == 13 * 29  # 30 steps per clip, the env resets on the last one
            assert 0 < res["frames_tracked"] <= res["frames_total"]
            frames = [m["frames"] for m in res["per_motion"]]
            assert sum(frames) == res["frames_tracked"] and max(frames) <= 29
            success = [m["success"] for m in res["per_motion"]]
            assert res["succ"] == pytest.approx(100.0 * np.mean(success))
            assert all(m["frames"] == 29 for m in res["per_motion"] if m["success"])
            for k in ("mpjpe", "mpkpe", "vel", "slip", "mpd"):
                assert np.isfinite(res["mean"][k]) and res["mean"][k] >= 0.0, (split, k)
    table = (out / "comparison.md").read_text()
    assert "| fast |" in table and "| base (before) |" in table
    for col in ("target lowq: Succ", "source stable: E_mpjpe (rad)", "E_mpkpe", "E_vel", "Slip", "E_mpd"):
        assert col in table
    assert len((out / "per_motion.csv").read_text().splitlines()) == 1 + 2 * 2 * 13
    log = (out / "fast_s0" / "train_log.txt").read_text()
    for key in ("parseval_loss", "kl_to_base", "residual_norm", "grad_norm_kl", "grad_norm_parseval"):
        assert key in log
    logged = rows[1]["logged_means"]  # per-run means of the per-term gradient norms, in results.json
    assert logged["grad_norm_ppo"] > 0 and logged["grad_norm_kl"] >= 0 and "grad_norm_parseval" in logged
    base, adapted = (
        torch.load(base_path, weights_only=False),
        torch.load(rows[1]["checkpoint"], weights_only=False),
    )
    for k, v in base["actor_state_dict"].items():  # the base inside the adapted actor is bit-identical
        assert torch.equal(adapted["actor_state_dict"][f"base.{k}"], v), k
    assert torch.count_nonzero(adapted["actor_state_dict"]["mlp.6.weight"]) > 0  # the residual learnt
    critic_moved = [
        not torch.equal(v, adapted["critic_state_dict"][k]) for k, v in base["critic_state_dict"].items()
    ]
    assert any(critic_moved)  # critic initialised from the base's, then fine-tuned
    assert adapted["config"]["adapt"]["variant"] == "fast"

    # --eval_interval: the target evaluated after iteration 1 too; the run trains exactly as without it
    curve_out = tmp_path / "adapt_curve"
    adapt.main(args + ["--eval_steps", "30", "--out", str(curve_out), "--residual_hidden_dims", "64,32,16",
                       "--eval_interval", "1"])  # fmt: skip
    curve_rows = json.loads((curve_out / "results.json").read_text())["rows"]
    curve = curve_rows[1]["target_curve"]
    assert [p["iteration"] for p in curve] == [0, 1, 2]
    base_target = curve_rows[0]["target"]  # the iteration-0 point is the base row's, not re-evaluated
    assert curve[0] == {"iteration": 0, "succ": base_target["succ"], "frames": base_target["frames_tracked"],
                        "mpjpe": base_target["mean"]["mpjpe"]}  # fmt: skip
    assert curve[-1]["succ"] == rows[1]["target"]["succ"]
    assert curve[-1]["frames"] == rows[1]["target"]["frames_tracked"]
    assert 0 < curve_rows[1]["probe_s"] < curve_rows[1]["wall_s"] and "seconds" not in curve[0]
    with_probes = torch.load(curve_rows[1]["checkpoint"], weights_only=False)["actor_state_dict"]
    for k, v in adapted["actor_state_dict"].items():
        assert torch.equal(with_probes[k], v), k
    assert (curve_out / "curves_target_eval.png").stat().st_size > 0
    assert "first iteration at" not in (curve_out / "comparison.md").read_text()  # no residual group
    # finetune starts as the base too: its iteration-0 point is the base row's, not evaluated again
    evaluated = []
    evaluate = adapt.MotionSetEvaluator.__call__

    def counted(self, policy, method):
        evaluated.append(method)
        return evaluate(self, policy, method)

    monkeypatch.setattr(adapt.MotionSetEvaluator, "__call__", counted)
    adapt.main(args + ["--eval_steps", "30", "--out", str(tmp_path / "ft"), "--variant", "finetune",
                       "--eval_interval", "1"])  # fmt: skip
    monkeypatch.undo()
    assert "finetune_s0 @1" in evaluated and "finetune_s0 @0" not in evaluated
    ft = json.loads((tmp_path / "ft" / "results.json").read_text())["rows"]
    assert ft[1]["target_curve"][0]["frames"] == ft[0]["target"]["frames_tracked"]

    # --resume keeps the rows already measured (no retraining, no re-evaluation) and adds the new variants
    common = args + ["--eval_steps", "30", "--out", str(out), "--residual_hidden_dims", "64,32,16"]
    adapt.main(common + ["--variant", "fast,frozen,fast", "--resume", "true"])
    saved = json.loads((out / "results.json").read_text())
    resumed = saved["rows"]
    assert [r["variant"] for r in resumed] == ["base (before)", "frozen", "fast"]  # VARIANTS' order, once
    assert resumed[0] == rows[0] and resumed[2] == rows[1]  # kept exactly as measured
    frozen = resumed[1]["target"]
    assert frozen["method"] == "frozen_s0" and frozen["per_motion"] == rows[0]["target"]["per_motion"]
    assert saved["settings"]["num_worlds"] == 16 and len(saved["settings"]["base_sha256"]) == 64
    for flag, value, message in (("--budget", "3", "budget: 2 there, 3 now"),
                                 ("--kl_coef", "0.01",
                                  "kl_coef: 0.0001 there, 0.01 now; its coefficients are --coefficients pap"),
                                 ("--std_mode", "shared", "'base' there, 'shared' now")):  # fmt: skip
        with pytest.raises(SystemExit, match=message):
            adapt.main(common + [flag, value, "--resume", "true"])
    # seeds split over calls: a second seed adds rows, keeps the first seed's, and the table aggregates
    adapt.main(common + ["--variant", "frozen", "--seeds", "1", "--resume", "true"])
    saved = json.loads((out / "results.json").read_text())
    keys = [(r["variant"], r["seed"]) for r in saved["rows"]]
    assert keys == [("base (before)", None), ("frozen", 0), ("frozen", 1), ("fast", 0)]
    assert saved["rows"][3] == resumed[2]
    table = (out / "comparison.md").read_text()
    assert "| frozen | 2 |" in table and "| fast | 1 |" in table and (out / "pareto.png").stat().st_size > 0
    # --max_minutes: a fresh call's first run always starts, a next one that would end past the budget
    # does not; a resumed call judges its first run by the resumed runs' times already
    budgeted = ["--variant", "frozen", "--seeds", "2,3", "--max_minutes", "1e-6", "--resume", "true"]
    fresh = (
        common[: common.index("--out")]
        + ["--out", str(tmp_path / "fresh")]
        + common[common.index("--out") + 2 :]
    )
    adapt.main(fresh + budgeted)
    keys = [
        (r["variant"], r["seed"])
        for r in json.loads((tmp_path / "fresh" / "results.json").read_text())["rows"]
    ]
    assert ("frozen", 2) in keys and ("frozen", 3) not in keys
    adapt.main(common + budgeted)  # fast_s0 took seconds: neither fits
    keys = [(r["variant"], r["seed"]) for r in json.loads((out / "results.json").read_text())["rows"]]
    assert ("frozen", 2) not in keys and ("frozen", 3) not in keys
    with pytest.raises(SystemExit, match="--max_minutes 0.0: must be > 0"):
        adapt.main(common + ["--max_minutes", "0"])
    # --eval_repeats: every row also gets its noisy copies' outcome, and comparison.md their table
    copies_out = tmp_path / "copies"
    noisy = fresh[: fresh.index("--out")] + ["--out", str(copies_out)] + fresh[fresh.index("--out") + 2 :]
    adapt.main(noisy + ["--variant", "frozen", "--eval_repeats", "2"])
    saved = json.loads((copies_out / "results.json").read_text())
    base_copies, frozen_copies = (r["perturbed"] for r in saved["rows"])
    assert base_copies == frozen_copies and base_copies["target"]["repeats"] == 2
    assert base_copies["target"]["noise_scale"] == 0.1 and len(base_copies["source"]["succ_per_copy"]) == 2
    assert len(set(base_copies["target"]["mpjpe_per_copy"])) == 2  # the copies draw their own noise
    assert base_copies["target"]["succ_noise_free"] == saved["rows"][0]["target"]["succ"]
    without = json.loads((tmp_path / "fresh" / "results.json").read_text())["rows"][0]
    assert {k: saved["rows"][0][k] for k in ("target", "source")} == {
        k: without[k] for k in ("target", "source")
    }
    assert sorted(base_copies["target"]["clip_success_rate"]) == sorted(
        m["motion"] for m in saved["rows"][0]["target"]["per_motion"])  # fmt: skip
    assert (saved["settings"]["eval_repeats"], saved["settings"]["eval_repeat_noise"]) == (2, 0.1)
    assert "Succ over 2 noisy copies of every clip" in (copies_out / "comparison.md").read_text()
    with pytest.raises(SystemExit, match="eval_repeats: 2 there, 3 now"):
        adapt.main(noisy + ["--variant", "frozen", "--eval_repeats", "3", "--resume", "true"])
    refused = {"--eval_repeats 0: must be >= 1": ["--eval_repeats", "0"],
               "read only with --eval_repeats K > 1": ["--eval_repeat_noise", "0.2"]}  # fmt: skip
    for message, flags in refused.items():
        with pytest.raises(SystemExit, match=message):
            adapt.main(common + flags)
    # a sweep of one coefficient is its own results file: a comparison's is refused
    with pytest.raises(SystemExit, match="sweep: None there, 'kl_coef' now"):
        adapt.main(common + ["--variant", "kl", "--sweep", "kl=1e-3,1e-2", "--resume", "true"])
    torch.save(torch.load(base_path, weights_only=False) | {"iter": 99}, base_path)  # another base file
    with pytest.raises(SystemExit, match="base_sha256"):
        adapt.main(common + ["--resume", "true"])
    (out / "results.json").write_text('{"settings": {}, "rows": null}')
    with pytest.raises(SystemExit, match="not a results file of fast_warp.adapt"):
        adapt.main(common + ["--resume", "true"])
    with pytest.raises(SystemExit, match="--variant 'fast,bogus'"):
        adapt.main(["--variant", "fast,bogus", "--out", str(tmp_path / "x")])

    # the adapted checkpoint evaluates without the base file it was adapted from (its state holds the base)
    from fast_warp.eval.policies import checkpoint_actor

    base_path.unlink()
    obs = env.get_observations()
    actor = checkpoint_actor(rows[1]["checkpoint"], obs, env.num_actions, torch.device("cpu"))
    assert torch.isfinite(actor(obs)).all()


class HoldDefaultPose(torch.nn.Module):
    def forward(self, obs: TensorDict) -> torch.Tensor:
        return torch.zeros(obs.batch_size[0], 29)


def test_segment_evaluation_runs_one_world_per_segment():
    """--eval_segment_s: a clip longer than S is cut into S-second pieces, one world each, and succeeds
    only when all its pieces do (fast_warp.eval's --segment-s); the measurable frames are the same."""
    from fast_warp import adapt
    from fast_warp.env import EnvConfig

    cfg = EnvConfig(num_worlds=4, device="cpu")
    motions = adapt.eval_motions("bundled:stable", 30)[:3]  # 30 steps each: two 15-step (0.3 s) pieces
    whole = adapt.MotionSetEvaluator(cfg, motions, "stable", "train", 16)
    cut = adapt.MotionSetEvaluator(cfg, motions, "stable", "train", 16, segment_s=0.3)
    capped = adapt.MotionSetEvaluator(cfg, motions, "stable", "train", 4, segment_s=0.3)
    assert (whole.env.num_envs, cut.env.num_envs, capped.env.num_envs) == (3, 6, 4)
    policy = HoldDefaultPose()
    res_whole, res_cut, res_capped = (e(policy, "hold") for e in (whole, cut, capped))
    assert res_whole.frames_total == res_cut.frames_total == 3 * 29
    for a, b in zip(res_cut.per_motion, res_capped.per_motion, strict=True):  # batching: float32 order only
        assert (a["success"], a["frames"]) == (b["success"], b["frames"])
        assert a["mpjpe"] == pytest.approx(b["mpjpe"], rel=1e-4)
    # each piece restarts in its reference state: holding the default pose drifts less far in pieces
    assert res_cut.mean["mpkpe"] < 0.8 * res_whole.mean["mpkpe"]
    with pytest.raises(SystemExit, match="--eval_segment_s 0.0: must be > 0"):
        adapt.main(["--eval_segment_s", "0"])


class Flail(torch.nn.Module):
    """Large constant targets: the robot falls within a few steps (batches end early)."""

    def forward(self, obs: TensorDict) -> torch.Tensor:
        return torch.full((obs.batch_size[0], 29), 2.0)


class Feedback(torch.nn.Module):
    """Actions from the first observations: observation noise changes what it does."""

    def forward(self, obs: TensorDict) -> torch.Tensor:
        return 0.3 * torch.tanh(obs["policy"][:, :29])


def test_noisy_copies_meet_the_same_draws_for_every_policy():
    """--eval_repeats' copies: the noise stream restarts with every batch, so one policy evaluated before
    and after another (which falls at once, so its batches end early) gets the same outcome."""
    from fast_warp import adapt
    from fast_warp.env import EnvConfig

    cfg = EnvConfig(num_worlds=4, device="cpu")
    motions = adapt.eval_motions("bundled:stable", 30)[:3]
    ev = adapt.MotionSetEvaluator(cfg, motions, "stable", "train", 4, repeats=2, noise_scale=0.5)
    assert ev.copies_env.num_envs == 4  # 6 copies: two batches
    first = ev.perturbed(Feedback(), "feedback", 0.0)
    flail = ev.perturbed(Flail(), "flail", 0.0)
    again = ev.perturbed(Feedback(), "feedback", 0.0)
    # the same draws: the same outcome, errors to 1e-4 (some state of the previous rollout carries over at
    # the 1e-6 level); without the restart the errors differ by about 3 %
    exact = ("succ_per_copy", "frames_per_copy", "clip_success_rate")
    assert {k: first[k] for k in exact} == {k: again[k] for k in exact} and flail != first
    assert again["mpjpe_per_copy"] == pytest.approx(first["mpjpe_per_copy"], rel=1e-4)
    assert len(set(first["mpjpe_per_copy"])) == 2  # the two copies draw different noise


def test_seed_table_and_pareto_plot(tmp_path):
    """Mean ± std over seeds (ddof 0) per group, and a Pareto PNG with the paper's point marked."""
    from fast_warp import adapt_report
    from fast_warp.eval.metrics import MotionSetResult

    def res(succ: float, mpjpe: float, split: str) -> MotionSetResult:
        mean = {k: mpjpe for k in adapt_report.EVAL_METRICS}
        return MotionSetResult("m", f"{split} set", "train", 4, succ, mean, dict(mean), 10, 20)

    rows = [{"variant": "base (before)", "seed": None, "target": res(25, 0.2, "target"),
             "source": res(100, 0.1, "source")}]  # fmt: skip
    for value, succ in ((1e-4, (50.0, 75.0)), (1e-2, (25.0, 25.0))):
        for seed, s in enumerate(succ):
            split = {"target": res(s, 0.1 + seed, "target"), "source": res(100 - s, 0.1, "source")}
            rows.append({"variant": "kl", "seed": seed, "setting": value, **split})
    groups = adapt_report.seed_groups(rows, "kl_coef")
    assert list(groups) == ["base (before)", "kl kl_coef=0.0001", "kl kl_coef=0.01"]
    table = adapt_report.comparison_table(rows, "kl_coef")
    assert "| kl kl_coef=0.0001 | 2 | 62.5 ± 12.5 | 0.6000 ± 0.5000 |" in table
    assert "| kl kl_coef=0.01 | 2 | 25.0 ± 0.0 |" in table and "| base (before) | 1 |" in table
    mean = adapt_report.mean_over_seeds("x", groups["kl kl_coef=0.0001"], "target")
    assert mean.succ == 62.5 and mean.mean["mpjpe"] == pytest.approx(0.6) and mean.std["mpjpe"] == 0.5
    path = adapt_report.plot_pareto(groups, tmp_path / "pareto.png", "sweep", {"kl kl_coef=0.0001"})
    assert path.stat().st_size > 10_000
    # the radar leaves out frozen (the base again) and a method that tracks no clip of either set
    succ = {adapt_report.BASE_ROW: 25, "frozen": 25, "scratch": 0, "fast": 50}
    means = {label: {s: res(v, 0.1, s) for s in ("target", "source")} for label, v in succ.items()}
    assert adapt_report.radar_methods(means) == (
        ["base (before)", "fast"],
        ["frozen (the base)", "scratch (tracks no clip)"],
    )


def test_iterations_to_reach_the_residuals_final_success(tmp_path):
    """The "converges faster" table: first evaluated iteration where the seed mean reaches the residual's
    final seed-mean target success, and that as a share of the residual's own."""
    from fast_warp import adapt_report

    def row(variant: str, seed: int, succ: list[float]) -> dict:
        points = [{"iteration": 10 * i, "succ": s, "frames": 0, "mpjpe": 0.1} for i, s in enumerate(succ)]
        return {"variant": variant, "seed": seed, "target_curve": points}

    rows = [{"variant": "base (before)", "seed": None},
            row("residual", 0, [40, 45, 50, 55, 60]), row("residual", 1, [40, 45, 50, 55, 50]),
            row("fast", 0, [40, 50, 60, 60, 60]), row("fast", 1, [40, 50, 50, 60, 60]),
            row("kl", 0, [40, 41, 42, 43, 44])]  # fmt: skip
    groups = adapt_report.seed_groups(rows, None)
    its, mean, std = adapt_report.mean_curve(adapt_report.seed_eval_curves(groups)["fast"])
    assert its.tolist() == [0, 10, 20, 30, 40] and mean.tolist() == [40, 50, 55, 60, 60]
    assert std.tolist() == [0, 0, 5, 0, 0]
    table = adapt_report.iterations_to_reach(groups)
    assert "residual's final 55.0 %" in table
    assert "| residual | 2 | 55.0 | 30 | 100 % |" in table
    assert "| fast | 2 | 60.0 | 20 | 67 % |" in table
    assert "| kl | 1 | 44.0 | not reached |  |" in table
    assert adapt_report.iterations_to_reach(groups, reference="parseval") is None
    assert adapt_report.iterations_to_reach(adapt_report.seed_groups(rows[:1], None)) is None
    path = adapt_report.plot_curves(adapt_report.seed_eval_curves(groups), tmp_path / "c.png", "t", "y")
    assert path.stat().st_size > 5_000


def test_merge_combines_parts_of_one_comparison(tmp_path, capsys):
    """--merge: parts split over processes become one results.json (runs sorted, run folders copied, the
    checkpoint path following them); parts measured differently, a run in two parts and flags that would
    not take effect are refused."""
    import json

    from fast_warp import adapt, adapt_report
    from fast_warp.eval.metrics import MotionSetResult

    def res(succ: float, split: str, frames: int = 10) -> MotionSetResult:
        mean = {k: 0.1 for k in adapt_report.EVAL_METRICS}
        return MotionSetResult("m", f"{split} set", "train", 4, succ, mean, dict(mean), frames, 20)

    def part(name: str, seed: int, settings: dict, base_frames: int = 10) -> Path:
        d = tmp_path / name
        rows = [{"variant": "base (before)", "seed": None, "target": res(25, "target", base_frames),
                 "source": res(100, "source")}]  # fmt: skip
        for variant, succ in (("residual", 50.0 + seed), ("fast", 75.0 - seed)):
            run = d / f"{variant}_s{seed}"
            run.mkdir(parents=True)
            (run / "adapted.pt").write_bytes(b"weights")
            rows.append({"variant": variant, "seed": seed, "run": run.name,
                         "checkpoint": str(run / "adapted.pt"), "target": res(succ, "target"),
                         "source": res(100, "source"), "wall_s": 1.0})  # fmt: skip
        adapt.write_results(adapt.AdaptRun(), settings, rows, d / "results.json")
        return d

    settings = {"motions": "corpus:m", "budget": 50, "sweep": None, "base_sha256": "ab"}
    a, b = part("a", 0, settings), part("b", 1, settings, base_frames=11)
    out = tmp_path / "merged"
    adapt.main(["--merge", f"{a},{b}", "--out", str(out)])
    saved = json.loads((out / "results.json").read_text())
    keys = [(r["variant"], r["seed"]) for r in saved["rows"]]
    assert keys == [("base (before)", None), ("residual", 0), ("residual", 1), ("fast", 0), ("fast", 1)]
    # a's base row; a results file from before a setting existed reads as made with that setting's default
    assert saved["settings"] == {**settings, **adapt.LATER_KEYS}
    assert saved["rows"][0]["target"]["frames_tracked"] == 10
    note = capsys.readouterr().out.replace(str(tmp_path) + "/", "")
    assert (
        "b's base row differs from a's (target, source: 25.00 % in 11 frames, 100.00 % in 10 frames" in note
    )
    for r in saved["rows"][1:]:
        assert Path(r["checkpoint"]) == out / r["run"] / "adapted.pt"
        assert Path(r["checkpoint"]).read_bytes() == b"weights"
    table = (out / "comparison.md").read_text()
    assert "| residual | 2 | 50.5 ± 0.5 |" in table and "| fast | 2 | 74.5 ± 0.5 |" in table
    assert (out / "radar.png").stat().st_size > 0 and (out / "pareto.png").stat().st_size > 0

    other = part("c", 2, {**settings, "budget": 20})
    with pytest.raises(SystemExit, match="other settings than .*budget: 20 there, 50 in"):
        adapt.main(["--merge", f"{a},{other}", "--out", str(tmp_path / "m2")])
    # OUT merged before and merged again with its parts: each run once; the same run measured differently
    # in two parts is refused
    adapt.main(["--merge", f"{out},{a},{b}", "--out", str(out)])
    assert len(json.loads((out / "results.json").read_text())["rows"]) == 5
    clash = part("d", 0, settings)
    saved_d = json.loads((clash / "results.json").read_text())
    saved_d["rows"][1]["target"]["succ"] = 10.0
    (clash / "results.json").write_text(json.dumps(saved_d))
    with pytest.raises(SystemExit, match="run residual_s0 is in both .* with different results"):
        adapt.main(["--merge", f"{a},{clash}", "--out", str(tmp_path / "m3")])
    # a part made on another machine: its checkpoint path is rebuilt under OUT from the run's folder name
    remote = json.loads((b / "results.json").read_text())
    for r in remote["rows"][1:]:
        r["checkpoint"] = f"/elsewhere/runs/b/{r['run']}/adapted.pt"
    (b / "results.json").write_text(json.dumps(remote))
    adapt.main(["--merge", f"{a},{b}", "--out", str(tmp_path / "m4")])
    for r in json.loads((tmp_path / "m4" / "results.json").read_text())["rows"][1:]:
        assert r["checkpoint"] == str(tmp_path / "m4" / r["run"] / "adapted.pt")
    assert json.loads((tmp_path / "m4" / "results.json").read_text())["args"] == {
        "merge": f"{a},{b}", "out": str(tmp_path / "m4")}  # fmt: skip
    with pytest.raises(SystemExit, match="exists and is not one of the merged parts"):
        adapt.main(["--merge", f"{a},{b}", "--out", str(other)])
    with pytest.raises(SystemExit, match="--merge takes only --out: --budget, --seeds would not take effect"):
        adapt.main(["--merge", f"{a},{b}", "--out", str(out), "--budget", "3", "--seeds", "1"])
    with pytest.raises(SystemExit, match="no results of fast_warp.adapt at .*nope/results.json"):
        adapt.main(["--merge", f"{a},{tmp_path / 'nope'}", "--out", str(out)])
    with pytest.raises(SystemExit, match="expected distinct folders"):
        adapt.main(["--merge", f"{a},{a}", "--out", str(out)])


class BuiltEvaluators(Exception):
    pass


@pytest.mark.parametrize("flag", [False, True])
def test_eval_deterministic_reaches_the_evaluators(tmp_path, monkeypatch, flag):
    """--eval_deterministic builds both evaluation envs with sim.deterministic; training envs keep the base
    run's physics. The flag is part of the settings a resumed or merged row must share."""
    from fast_warp import adapt

    seen = []

    class Recorder:
        def __init__(self, base_cfg, *args, **kwargs):
            seen.append(base_cfg.sim.deterministic)
            if len(seen) == 2:
                raise BuiltEvaluators

    monkeypatch.setattr(adapt, "MotionSetEvaluator", Recorder)
    with pytest.raises(BuiltEvaluators):
        adapt.main(["--out", str(tmp_path), "--eval_deterministic", str(flag).lower()])
    assert seen == [flag, flag]
    assert "eval_deterministic" in adapt.RESUME_KEYS


def test_finetune_starts_as_exactly_the_base(tmp_path):
    """finetune loads the base's whole actor: at iteration 0 its actions are the base's, bit for bit. This
    is why --eval_interval reuses the base row as finetune's iteration-0 point, as for a residual."""
    from fast_warp import adapt
    from fast_warp.config_cli import to_dict
    from fast_warp.env import EnvConfig, TrackingEnv
    from fast_warp.training.checkpoint import load_checkpoint
    from fast_warp.training.ppo import FastRunner, build_train_cfg, train_preset

    torch.manual_seed(0)
    train, env_cfg = train_preset("cpu"), EnvConfig(num_worlds=8, device="cpu")
    env = TrackingEnv(env_cfg)
    runner = FastRunner(
        env, build_train_cfg(train), None, "cpu", {"train": to_dict(train), "env": to_dict(env_cfg)}
    )
    with torch.no_grad():  # a base unlike a fresh init of the same seed
        for p in runner.alg.actor.parameters():
            p.add_(0.05 * torch.randn_like(p))
    base_path = tmp_path / "base.pt"
    runner.save(str(base_path))
    base = adapt.base_policy(env, train, load_checkpoint(str(base_path)))
    obs = env.get_observations()
    seen = []

    def at_start(r, k: int) -> None:
        if k == 0:
            with torch.no_grad():
                seen.append(torch.equal(r.alg.get_policy().eval()(obs), base(obs)))
            r.alg.train_mode()

    adapt.adapt_variant(env, train, AdaptConfig(variant="finetune", budget=1), str(base_path), None,
                        on_iteration=at_start)  # fmt: skip
    assert seen == [True]

"""``UpdateGraph`` (``train.cuda_graph_update``) on a CPU: the captured update is ``_sync_free_update``.

A CUDA graph replays the kernels it recorded on the tensors it recorded. The stand-in capture here
(``capture=lambda body: body``) records nothing and replays by running the body again on the same static
tensors: it checks everything the graph relies on besides CUDA itself (the rollout restaged into static
buffers, the shuffle drawn outside, the learning rate refilled, the normalisers' rebound buffers bound
back, a new key captured again) against an un-graphed twin, update after update.
"""

import copy
import weakref
from collections.abc import Callable
from dataclasses import replace

import pytest
import torch

from fast_warp.training.ppo import FastPPO, train_preset
from fast_warp.training.update_graph import UpdateGraph

from . import ToyEnv, ToyEnvConfig, algorithm_state, collect_rollout, one_torch_thread  # noqa: F401
from .test_sync_free_update import BASE, CASES, _filled


def _stand_in(body: Callable[[], None]) -> Callable[[], None]:
    """The CPU's CUDA graph: capturing runs nothing, a replay runs the body again."""
    return body


def _graphed(changes: dict, algorithm: dict | None = None, capture=_stand_in) -> tuple[FastPPO, UpdateGraph]:
    """``_filled``'s sync-free algorithm with an ``UpdateGraph`` attached, as ``cuda_graph_update`` does."""
    alg = _filled(True, changes, algorithm)
    graph = UpdateGraph(alg, capture=capture)
    alg._update_graph = graph
    alg._configure_optimizer()
    return alg, graph


def _new_rollout(alg: FastPPO, k: int) -> None:
    """A fresh rollout (``compute_returns`` rebinds ``storage.advantages``), the same for same-state twins."""
    torch.manual_seed(50 + k)
    collect_rollout(alg, ToyEnv(ToyEnvConfig(num_worlds=8, seed=k)), BASE.num_steps_per_env)


def _update(alg: FastPPO, k: int) -> dict[str, float]:
    torch.manual_seed(k)  # the shuffle and the actions sampled in the forward passes
    return alg.update()


def _assert_same(graphed: FastPPO, eager: FastPPO) -> None:
    assert graphed.learning_rate == eager.learning_rate
    g_state, e_state = algorithm_state(graphed), algorithm_state(eager)
    assert g_state.keys() == e_state.keys()
    for key, value in e_state.items():
        torch.testing.assert_close(g_state[key], value, rtol=0, atol=0, msg=key)  # normalisers too


EQUALITY_CASES = ["default", "raises", "lowers", "fixed_schedule", "bf16_unclipped_value_loss",
                  "advantages_per_minibatch"]  # fmt: skip


@pytest.mark.parametrize("case", EQUALITY_CASES)
def test_graphed_update_equals_the_sync_free_update(case):
    """Update 1 warms up eagerly, update 2 captures, update 3 replays, each on a new rollout: all three
    equal the un-graphed update exactly (losses, learning rate, weights, Adam state, normalisers)."""
    changes, algorithm, _ = CASES.get(case, ({}, {}, None))
    (alg, graph), eager = _graphed(changes, algorithm), _filled(True, changes, algorithm)
    assert eager._update_graph is None
    for k in range(1, 4):
        if k > 1:
            _new_rollout(alg, k)
            _new_rollout(eager, k)
        if k == 3:  # set from outside (as a warm start does): the replay must read it, not its last value
            alg.learning_rate = eager.learning_rate = 7e-4
        losses = _update(alg, k)
        assert losses == _update(eager, k), k  # exact: same kernels in the same order
        assert graph.captures == (0 if k == 1 else 1)
        _assert_same(alg, eager)
    assert alg.last_stats == eager.last_stats
    if case == "fixed_schedule":
        assert alg.learning_rate == 7e-4
    assert all(type(g["lr"]) is float and g["lr"] == alg.learning_rate for g in alg.optimizer.param_groups)


def test_each_run_restages_the_rollout_and_draws_the_shuffle():
    """The static buffers hold the storage's current rollout (not the one captured, nor the storage's own
    tensors) and the static index is this update's ``torch.randperm``, as rsl-rl's generator draws it."""
    alg, graph = _graphed({})
    _update(alg, 1)
    _new_rollout(alg, 2)
    _update(alg, 2)  # captured
    n_obs = len(alg.storage.observations.keys())
    captured_advantages = graph._rollout[n_obs + 2].clone()  # groups, actions, values, advantages, ...
    _new_rollout(alg, 3)
    _update(alg, 3)  # replayed
    assert graph.captures == 1
    sources = graph._sources()
    assert len(graph._rollout) == len(sources) == n_obs + 5 + len(alg.storage.distribution_params)
    for static, src in zip(graph._rollout, sources, strict=True):
        assert static.data_ptr() != src.data_ptr()  # a copy the graph owns
        torch.testing.assert_close(static, src, rtol=0, atol=0)
    advantages = alg.storage.advantages.flatten(0, 1)
    assert not torch.equal(advantages, captured_advantages)  # the rollout did change
    n = alg.storage.num_envs * alg.storage.num_transitions_per_env
    assert torch.equal(graph._indices.sort().values, torch.arange(n))  # a permutation
    torch.manual_seed(3)
    assert torch.equal(graph._indices, torch.randperm(n))  # the draw of update 3's seed


def test_rebound_normaliser_buffers_are_bound_back_before_each_replay():
    """rsl-rl's normaliser rebinds ``_std`` (``torch.sqrt(_var)``) after each update. Before a replay the
    tensor the graph recorded is refilled with the current values and bound back into the module."""
    seen = []

    def recording(body: Callable[[], None]) -> Callable[[], None]:
        def replay() -> None:
            seen.append([(m, m._buffers["_std"], m._var.clone()) for m in normalisers])
            body()

        return replay

    alg, graph = _graphed({}, capture=recording)
    normalisers = [alg.actor.obs_normalizer, alg.critic.obs_normalizer]
    for k in range(1, 4):
        if k > 1:
            _new_rollout(alg, k)
        _update(alg, k)
    assert graph.captures == 1 and len(seen) == 2  # updates 2 and 3 replayed
    bound = {id(t): (m, name) for m, name, t in graph._bound}
    for m in normalisers:
        assert m._std is not seen[1][normalisers.index(m)][1]  # the update rebound it once more
    for (m, std, var), (_, std_before, var_before) in zip(seen[1], seen[0], strict=True):
        assert std is std_before and bound[id(std)] == (m, "_std")  # the very tensor recorded
        torch.testing.assert_close(std, torch.sqrt(var), rtol=0, atol=0)  # holding the current values
        assert not torch.equal(var, var_before)  # which had moved since the capture


def test_new_optimizer_state_warms_up_and_captures_again():
    """New Adam state tensors (a resume) change the key: the next update runs eagerly, the one after
    captures a second graph; results stay those of the un-graphed twin doing the same."""
    (alg, graph), eager = _graphed({}), _filled(True, {})
    for k in range(1, 6):
        if k > 1:
            _new_rollout(alg, k)
            _new_rollout(eager, k)
        if k == 3:
            key = graph._key_now()
            for a in (alg, eager):
                a.optimizer.load_state_dict(copy.deepcopy(a.optimizer.state_dict()))
                a._configure_optimizer()  # as FastPPO.load does
            assert graph._key_now() != key
        assert _update(alg, k) == _update(eager, k), k
        assert graph.captures == {1: 0, 2: 1, 3: 1, 4: 2, 5: 2}[k], k
        assert (graph._replay is None) == (k in (1, 3)), k
        _assert_same(alg, eager)


@pytest.mark.parametrize("setting", ["entropy_coef", "clip_param", "adam_eps"])
def test_a_changed_constant_captures_again(setting):
    """A coefficient the capture bakes in (PPO's, or Adam's eps) changed between updates: the next update
    runs eagerly with the new value and the one after captures again, equal to the un-graphed twin."""
    (alg, graph), eager = _graphed({}), _filled(True, {})
    for k in range(1, 5):
        if k > 1:
            _new_rollout(alg, k)
            _new_rollout(eager, k)
        if k == 3:
            for a in (alg, eager):
                if setting == "adam_eps":
                    a.optimizer.param_groups[0]["eps"] = 1e-5
                else:
                    setattr(a, setting, getattr(a, setting) * 0.5)
        assert _update(alg, k) == _update(eager, k), k
        assert graph.captures == {1: 0, 2: 1, 3: 1, 4: 2}[k], k
        _assert_same(alg, eager)


def test_flag_needs_cuda_and_excludes_torch_compile(monkeypatch):
    with pytest.raises(ValueError, match="cuda_graph_update: needs a CUDA device.*cpu"):
        _filled(True, {"cuda_graph_update": True})
    monkeypatch.setattr(FastPPO, "_graph_unsupported", lambda self: None)
    alg = _filled(True, {"cuda_graph_update": True})
    assert isinstance(alg._update_graph, UpdateGraph) and alg._update_graph.alg.device == alg.device
    assert all(g["capturable"] and g["fused"] for g in alg.optimizer.param_groups)  # a capturable step
    ref = weakref.ref(alg)
    del alg
    assert ref() is None  # the graph holds no strong reference back: freed without the cycle collector
    alg = _filled(True, {"cuda_graph_update": True})
    alg.compile(None)  # no compile: fine
    with pytest.raises(ValueError, match="cuda_graph_update: excludes train.torch_compile_mode"):
        alg.compile("default")
    with pytest.raises(ValueError, match="torch_compile_mode"):  # construct_algorithm compiles
        _filled(True, {"cuda_graph_update": True, "torch_compile_mode": "default"})


def test_graph_unsupported_reasons(monkeypatch):
    alg = _filled(False, {})
    assert "CUDA device" in alg._graph_unsupported()
    monkeypatch.setattr(alg, "device", "cuda:0")
    assert "sync-free update" in alg._graph_unsupported()
    alg.sync_free_update = True
    assert alg._graph_unsupported() is None
    monkeypatch.setattr(alg, "is_multi_gpu", True)
    assert "one GPU only" in alg._graph_unsupported()


def test_update_bench_skips_graphed_rows_off_cuda_and_refuses_them_by_name(capsys):
    from fast_warp.bench.update import VARIANTS, bench_update, graph_unavailable

    graphed = {v.name: v for v in VARIANTS if v.cuda_graph_update}
    assert set(graphed) == {"graphed", "graphed-bf16"}
    assert all(v.sync_free_update and v.fused_adam for v in graphed.values())
    assert graphed["graphed-bf16"].bf16 and not graphed["graphed"].bf16
    rows = bench_update([8], updates=1, device="cpu", preset="cpu", warmup=0)
    out = capsys.readouterr().out
    assert "skipping graphed, graphed-bf16: cuda_graph_update needs a CUDA device, not 'cpu'" in out
    assert [r["name"] for r in rows] == [v.name for v in VARIANTS if not v.cuda_graph_update]
    assert "| syncs | parity vs eager |" in out and "| n/a | n/a |" in out
    with pytest.raises(ValueError, match=r"\['graphed'\]: cuda_graph_update needs a CUDA device"):
        bench_update([8], device="cpu", preset="cpu", variants=["sync-free", "graphed"])
    assert "torch_compile_mode" in graph_unavailable("cuda", "default")
    assert graph_unavailable("cuda:0", None) is None


def test_update_bench_graphed_row_with_the_stand_in(monkeypatch, capsys):
    """The graphed row's path on a CPU (the stand-in for the graph): its update column, its sync count's
    update path and its parity with the eager twin (exact here)."""
    from fast_warp.bench import update as bench

    monkeypatch.setattr(bench, "graph_unavailable", lambda device, mode: None)
    monkeypatch.setattr(FastPPO, "_graph_unsupported", lambda self: None)
    monkeypatch.setattr(UpdateGraph.__init__, "__defaults__", (_stand_in,))
    rows = bench.bench_update([8], updates=2, device="cpu", preset="cpu", warmup=0,
                              variants=["sync-free-fused", "graphed"])  # fmt: skip
    out = capsys.readouterr().out
    assert "| graphed | sync-free, CUDA graph | fused | FP32 |" in out
    assert out.rstrip().endswith("| n/a | 0.0e+00, losses agree |")
    assert rows[0]["max_rel_diff"] is None and rows[1]["max_rel_diff"] == 0.0 and rows[1]["losses_agree"]
    alg, _ = _graphed({})
    assert bench.update_path(alg) == alg._graphed_update
    eager = _filled(True, {})
    assert bench.update_path(eager) == eager._sync_free_update


def test_parity_check_sees_a_wrong_replay(monkeypatch):
    """A replay on other data than the eager update's (here the static rollout scaled): parity shows it."""
    from fast_warp.bench.update import check_parity

    def wrong(body: Callable[[], None]) -> Callable[[], None]:
        def replay() -> None:
            for t in body.__self__._rollout:  # the UpdateGraph whose _body this is
                t.mul_(1.5)
            body()

        return replay

    monkeypatch.setattr(FastPPO, "_graph_unsupported", lambda self: None)
    monkeypatch.setattr(UpdateGraph.__init__, "__defaults__", (wrong,))
    parity = check_parity(replace(train_preset("cpu"), cuda_graph_update=True), 8, "cpu")
    assert parity["max_rel_diff"] > 1e-6 and not parity["losses_agree"]

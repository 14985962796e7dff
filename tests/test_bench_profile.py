"""The per-kernel profile's bookkeeping (names, owners, sums); the timing itself needs a GPU."""

from types import SimpleNamespace

import pytest

from fast_warp.bench.__main__ import main
from fast_warp.bench.profile import aggregate, group_totals, kernel_key, kernel_owners, owner_group


def rec(name: str, ms: float) -> SimpleNamespace:
    return SimpleNamespace(name=name, elapsed=ms)


def test_kernel_key_strips_warp_prefix_and_hash():
    assert kernel_key("forward kernel com_kernel_1a2b3c4d") == "com_kernel"
    assert kernel_key("forward kernel _update_velocity_deadbeef") == "_update_velocity"
    assert kernel_key("builtin kernel memset_kernel") == "memset_kernel"
    assert kernel_key("memcpy DtoD") == "memcpy DtoD"  # not a kernel: kept as recorded
    assert kernel_key("forward kernel name_without_hash") == "name_without_hash"


def test_aggregate_sums_per_step_and_sorts_by_time():
    results = [rec("forward kernel a_00000000", 1.0), rec("forward kernel b_11111111", 0.5),
               rec("forward kernel a_00000000", 2.0), rec("memset", 0.5)]  # fmt: skip
    rows = aggregate(results, steps=2, owners={"a": "fast_warp.kernels.x", "b": "mujoco_warp._src.solver"})
    assert [r.name for r in rows] == ["a", "b", "memset"]
    a, b, m = rows
    assert a.calls_per_step == 1.0 and a.ms_per_step == pytest.approx(1.5) and a.share == pytest.approx(0.75)
    assert b.owner == "mujoco_warp._src.solver" and m.owner == "memcpy/memset"
    assert sum(r.share for r in rows) == pytest.approx(1.0)
    groups = group_totals(rows)
    assert list(groups) == ["task kernels (fast_warp)", "physics (mujoco_warp)", "memcpy/memset"]
    assert groups["task kernels (fast_warp)"] == pytest.approx((1.5, 0.75))
    assert aggregate([rec("forward kernel z_22222222", 1.0)], 1, {})[0].owner == "?"
    with pytest.raises(ValueError, match="steps 0"):
        aggregate(results, 0, {})


def test_kernel_owners_finds_our_kernels_by_module():
    import fast_warp.kernels.com  # noqa: F401  (registers com_kernel with Warp)

    owners = kernel_owners()
    assert owners["com_kernel"] == "fast_warp.kernels.com"
    assert owner_group(owners["com_kernel"]) == "task kernels (fast_warp)"
    assert owner_group("mujoco_warp._src.smooth") == "physics (mujoco_warp)"


def test_profile_cli_needs_cuda_and_top_is_profile_only(capsys):
    with pytest.raises(SystemExit, match="no CUDA activity timing; run it on a GPU"):
        main(["profile", "--num_worlds", "4", "--steps", "2", "--device", "cpu"])
    with pytest.raises(SystemExit):
        main(["env", "--top", "5", "--device", "cpu"])
    assert "--top: only for the profile benchmark" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["profile", "--top", "0", "--device", "cpu"])
    assert "--top 0: must be >= 1" in capsys.readouterr().err


def test_profile_env_steps_the_env_between_begin_and_end():
    from fast_warp.bench.profile import profile_env

    calls = []

    def begin(cuda_filter: int) -> None:
        calls.append(("begin", cuda_filter))

    def end() -> list:
        calls.append(("end",))
        return [rec("forward kernel com_kernel_0123abcd", 0.2)] * 3

    rows, wall_ms = profile_env(4, 3, "cpu", timer=(begin, end))
    kernels_builtins_memcpy_memset = 15
    assert [c[0] for c in calls] == ["begin", "end"] and calls[0][1] == kernels_builtins_memcpy_memset
    (row,) = rows
    assert row.owner == "fast_warp.kernels.com" and row.calls_per_step == 1.0 and wall_ms > 0


def test_kernel_owners_names_the_python_module_of_a_kernel_built_in_a_function():
    import warp as wp

    def make(value: float):
        @wp.kernel(module="unique")  # as mujoco_warp's solver builds its kernels: a Warp module each
        def fill(a: wp.array(dtype=float)):
            a[wp.tid()] = value

        return fill

    kernel = make(2.0)
    a = wp.zeros(2, dtype=float, device="cpu")
    wp.launch(kernel, 2, inputs=[a], device="cpu")
    owners = kernel_owners()
    assert owners[kernel.key] == __name__  # not the Warp module "make__locals__fill_<hash>"

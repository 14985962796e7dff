"""TWIST2 adapter: the 1432-d observation equals the documented layout element by element."""

import numpy as np
import pytest

from fast_warp.eval.external import TWIST2_ONNX, Twist2Policy, external_available

pytestmark = pytest.mark.skipif(
    external_available("twist2") is not None, reason=str(external_available("twist2"))
)


def test_observation_layout(hand_state, hand_ref):
    p = Twist2Policy()
    p.reset()
    p.last_action = np.arange(29) * 0.01
    obs = p.observation(hand_state, hand_ref)
    assert obs.shape == (1432,)
    mimic = np.concatenate([[1.0, 0.0], [0.75], [0.0, 0.0], [0.5], np.full(29, 0.1)])
    np.testing.assert_allclose(obs[:35], mimic, atol=1e-9)
    dq = 0.05 * np.linspace(-2.0, 2.0, 29)
    dq[[4, 5, 10, 11]] = 0.0
    proprio = np.concatenate(
        [
            0.25 * np.array([0.4, -0.8, 1.2]),
            [0.0, 0.0],
            np.linspace(-0.5, 0.5, 29) - p.DEFAULT,
            dq,
            p.last_action,
        ]
    )
    np.testing.assert_allclose(obs[35:127], proprio, atol=1e-9)
    obs_t = obs[:127]
    for h in range(10):  # history filled with the current obs at reset
        np.testing.assert_array_equal(obs[127 + 127 * h : 127 + 127 * (h + 1)], obs_t)
    np.testing.assert_array_equal(obs[1397:], obs[:35])
    # next step: the newest history slot (last) is the previous obs_t, the oldest slots still the reset fill
    p.last_action = np.zeros(29)
    obs2 = p.observation(hand_state, hand_ref)
    np.testing.assert_array_equal(obs2[127 + 127 * 9 : 127 + 127 * 10], obs_t)
    assert not np.array_equal(obs2[:127], obs_t)


def test_gains_and_action_map(hand_state, hand_ref):
    p = Twist2Policy(TWIST2_ONNX)
    assert p.gains.kp[3] == 150 and p.gains.kd[19] == 0.2 and p.gains.torque_limit[12] == 150
    p.reset()
    target = p.act(hand_state, hand_ref)
    assert target.shape == (29,) and np.isfinite(target).all()
    np.testing.assert_allclose(target, p.DEFAULT + 0.5 * np.clip(p.last_action, -10, 10))


WALK_001 = TWIST2_ONNX.parent / "motions" / "0807_yanjie_walk_001.pkl"


def _yaw(q: np.ndarray) -> float:
    w, x, y, z = q
    return float(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))


@pytest.mark.skipif(not WALK_001.is_file(), reason=f"missing {WALK_001}")
def test_walk_001_keeps_heading():
    """TWIST2 on its own clip keeps the reference heading for 4 s (a wrong yaw-rate sign fails at ~3 s).

    The raw clip starts with a corrupt recording frame (root turns 16 rad/s); the converter trims it,
    so the rollout starts cleanly at frame 0 (before the trim it warned and walked off at ~30°).
    """
    import warnings

    from fast_warp.eval.cpu_rollout import run_external
    from fast_warp.motions.convert import convert_file

    motion = convert_file(WALK_001, max_seconds=4.5)
    assert motion.preprocessing[0].startswith("trimmed 1 leading corrupt frame(s)")
    p = Twist2Policy()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no corrupt-start warning any more
        ep = run_external(p, motion, start=0, num_steps=200)
    assert ep.failed_at is None and ep.steps == 200
    dyaw = np.angle(np.exp(1j * (_yaw(ep.qpos[-1, 3:7]) - _yaw(motion.body_quat_w[200, 0]))))
    assert abs(np.degrees(dyaw)) < 15.0
    assert np.linalg.norm(ep.qpos[-1, :2] - motion.body_pos_w[200, 0, :2]) < 1.0
    assert ep.metrics["mpjpe"][0] < 0.08

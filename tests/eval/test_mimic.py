"""BeyondMimic/mjlab adapter: 154-d observation layout, gains from deploy.yaml, and the parity run."""

import numpy as np
import pytest

from fast_warp.eval.external import UNITREE_MIMIC_DIR, MimicPolicy, external_available, load_deploy_yaml

SKIP = external_available("unitree_mimic")
pytestmark = pytest.mark.skipif(SKIP is not None, reason=str(SKIP))


def test_observation_layout(hand_state, hand_ref):
    p = MimicPolicy()
    assert p.variant == "no_state_estimation"
    p.last_action = np.arange(29) * 0.01
    obs = p.observation(hand_state, hand_ref)
    assert obs.shape == (154,)
    np.testing.assert_array_equal(obs[:29], np.full(29, 0.1))
    np.testing.assert_array_equal(obs[29:58], np.full(29, 2.0))
    # robot torso yaw +90°, reference yaw 0: relative yaw −90°, R = [[0,1,0],[-1,0,0],[0,0,1]]
    np.testing.assert_allclose(obs[58:64], [0, 1, -1, 0, 0, 0], atol=1e-12)
    np.testing.assert_array_equal(obs[64:67], [0.4, -0.8, 1.2])
    np.testing.assert_allclose(obs[67:96], np.linspace(-0.5, 0.5, 29) - p.default)
    np.testing.assert_array_equal(obs[96:125], np.linspace(-2.0, 2.0, 29))
    np.testing.assert_array_equal(obs[125:], p.last_action)


def test_deploy_yaml_gains():
    d = load_deploy_yaml(UNITREE_MIMIC_DIR / "deploy.yaml")
    assert d["stiffness"][1] == 99.1 and d["damping"][20] == 1.1 and d["scale"][20] == 0.07
    np.testing.assert_array_equal(d["offset"], d["default_joint_pos"])


@pytest.mark.slow
def test_parity_dance1_subject2_whole_clip():
    """The mjlab-trained policy tracks all 131 s in our G1 scene without falling (root height < 0.25 m)."""
    from fast_warp.eval.cpu_rollout import run_external
    from fast_warp.kernels.terminations import TerminationConfig
    from fast_warp.motions.convert import convert_file

    motion = convert_file(UNITREE_MIMIC_DIR / "dance1_subject2.csv.gz")
    assert motion.duration > 130
    fall = TerminationConfig(root_height=0.25, anchor_gravity=None, ee_height=None, root_pos=None)
    ep = run_external(MimicPolicy(), motion, fall)
    assert ep.failed_at is None, f"fell at {ep.failed_at:.2f} s (reason bits {ep.reason})"
    assert ep.steps == motion.num_frames - 1
    dz = np.abs(ep.body_pos[:, 0, 2] - motion.body_pos_w[:, 0, 2])
    print(f"max root height error {dz.max():.3f} m; mpjpe {ep.metrics['mpjpe'][0]:.3f} rad")
    assert dz.max() < 0.2 and ep.metrics["mpjpe"][0] < 0.15

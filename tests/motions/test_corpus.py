"""Corpus manifests: selection by performer and pattern, the paper's augmentation, clear errors."""

import numpy as np
import pytest

from fast_warp.motions.corpus import bundled_corpora, load_corpus, load_manifest, select_files
from fast_warp.motions.format import MotionFormatError
from fast_warp.motions.sets import load_motions, motion_files

from .conftest import shared_motions, walking_clip, write_g1_csv


@pytest.fixture
def mini_root(tmp_path):
    """A G1 Moves-like folder: 4 clips by performers B, J, M and a manifest.csv."""
    src = tmp_path / "moves"
    src.mkdir()
    rows = ["clip,category,performer"]
    for i, who in enumerate("BJMB"):
        name = f"{who}_Clip{i}"
        write_g1_csv(src / f"{name}.csv.gz", *walking_clip(40, 60.0, seed=i), gz=True)
        rows.append(f"{name},dance,{who}")
    (src / "manifest.csv").write_text("\n".join(rows) + "\n")
    return tmp_path


def _manifest(tmp_path, text: str):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    return path


def test_performer_selection_and_augmented_copies(mini_root):
    path = _manifest(
        mini_root,
        """
sources:
  - {path: moves, source: g1moves, performers: [B, J], exclude: ["*3"]}
augment: {copies: 2, seed: 3}
""",
    )
    motions = load_corpus(str(path), root=str(mini_root), workers=1)
    names = [m.name for m in motions]
    assert names == ["B_Clip0", "B_Clip0_aug0", "B_Clip0_aug1", "J_Clip1", "J_Clip1_aug0", "J_Clip1_aug1"]
    original, copy = motions[0], motions[1]
    assert any("height: p25" in s for s in original.preprocessing)
    assert any("retimed" in s for s in copy.preprocessing) and copy.num_frames != original.num_frames
    # reproducible: the same manifest gives the same clips, bit for bit
    again = load_corpus(str(path), root=str(mini_root), workers=2)
    for a, b in zip(motions, again, strict=True):
        np.testing.assert_array_equal(a.body_pos_w, b.body_pos_w)


def test_height_adjustment_puts_the_feet_on_the_floor(mini_root):
    path = _manifest(mini_root, "sources: [{path: moves, source: g1moves, include: [M_*]}]\n")
    (motion,) = load_corpus(str(path), root=str(mini_root), workers=1)
    from fast_warp.motions.augment import Kinematics, lowest_foot_height

    k = Kinematics.from_motion(motion)
    assert abs(np.percentile(lowest_foot_height(k.root_pos, k.root_quat, k.joint_pos), 25)) < 1e-4


@pytest.mark.parametrize(
    "text,match",
    [
        ("sources: []\n", "non-empty 'sources'"),
        ("sources: [{path: moves, sauce: g1moves}]\n", "unknown key"),
        ("sources: [{path: moves, source: bvh}]\n", "is not one of"),
        ("sources: [{path: nowhere}]\n", "no clips at"),
        ("sources: [{path: moves, include: [Z_*]}]\n", "selects no clip"),
        ("sources: [{path: moves}, {path: moves}]\n", "appear twice"),
        ("sources: [{path: moves}]\naugment: {copies: -1}\n", "non-negative"),
        ("sources: [{path: moves\n", "not a readable YAML"),
        ("sources: [{path: moves}]\nfoot_lock: 'yes'\n", "foot_lock must be true or false"),
        ("sources: [{path: moves}]\nheight_adjust: 1\n", "height_adjust must be true or false"),
    ],
)
def test_bad_manifests_are_named(mini_root, text, match):
    path = _manifest(mini_root, text)
    with pytest.raises(MotionFormatError, match=match):
        corpus = load_manifest(str(path))
        select_files(corpus, mini_root)


def test_foot_lock_moves_the_root_and_records_it(mini_root):
    from fast_warp.motions.inspect import foot_skate

    plain = _manifest(mini_root, "sources: [{path: moves, source: g1moves, include: [M_*]}]\n")
    locked = mini_root / "locked.yaml"
    locked.write_text("sources: [{path: moves, source: g1moves, include: [M_*]}]\nfoot_lock: true\n")
    (a,) = load_corpus(str(plain), root=str(mini_root), workers=1)
    (b,) = load_corpus(str(locked), root=str(mini_root), workers=1)
    assert "foot lock" in b.preprocessing[-1] and not any("foot lock" in p for p in a.preprocessing)
    np.testing.assert_allclose(b.joint_pos, a.joint_pos, atol=1e-6)
    assert np.median(foot_skate(b)) <= np.median(foot_skate(a)) + 1e-9


def test_unknown_bundled_corpus_lists_the_known_ones():
    with pytest.raises(MotionFormatError, match="g1moves_train"):
        load_manifest("corpus:nope")
    assert {"g1moves_train", "g1moves_m", "asap_video", "twist2_walks"} <= set(bundled_corpora())


def test_folder_sets_load_exactly_what_is_there(tmp_path, walk_motion):
    walk_motion.save(tmp_path / "a.npz")
    write_g1_csv(tmp_path / "b.csv", *walking_clip(30))
    assert [m.name for m in load_motions(str(tmp_path))] == ["walk", "b"]
    write_g1_csv(tmp_path / "a.csv", *walking_clip(30))
    with pytest.raises(MotionFormatError, match="several files hold the clip"):
        motion_files(str(tmp_path))


def test_the_train_split_never_holds_performer_m_or_asap():
    root = shared_motions()
    corpus = load_manifest("corpus:g1moves_train")
    files = select_files(corpus, root)
    names = [p.name for p, _ in files]
    assert len([n for n in names if n[:2] in ("B_", "J_")]) == 39
    assert not [n for n in names if n.startswith("M_")] and not [p for p, _ in files if "asap" in str(p)]
    assert len([n for n in names if "walk" in n]) == 10

"""The pipeline at a working resolution below the images' (issue 18): masks written at the working size, the
pose and deformation run on the scaled rig, and the poses agree with the images' own resolution."""

from __future__ import annotations

import numpy as np
import pytest

N_FRAMES = 2


@pytest.fixture(scope="module")
def case(tmp_path_factory, pipeline_case):
    """The pipeline tests' 256×192 session (oracle keypoints: the hand is not what is tested here)."""
    return pipeline_case(tmp_path_factory.mktemp("pipeline_working"), n_frames=N_FRAMES, oracle=True)


def _run(case, name: str, working_width):
    from hmdo_geom.deform.solver import DeformOptions
    from hmdo_geom.deform.track import SequenceDeformOptions
    from hmdo_geom.objpose.estimate import PoseSearchOptions
    from hmdo_geom.pipeline import ReconstructOptions, reconstruct

    opts = ReconstructOptions(keypoints=case["keypoints"], hand_model=case["hand_model"], segment="classical",
                              pose=PoseSearchOptions(population=60, iterations=5, tracking_population=40),
                              deform=SequenceDeformOptions(deform=DeformOptions(max_iterations=2), metrics=False),
                              overlay_frames=1, working_width=working_width)
    out = case["root"] / name
    reconstruct(case["session"], case["rig"], case["template"], out, opts)
    return out


def _poses(out):
    from hmdo_geom.fileio import read_json

    return {r["frame"]: (np.array(r["R"]), np.array(r["t"])) for r in read_json(out / "poses.json")["frames"]}


def test_working_resolution_masks_pose_and_overlays(case):
    from hmdo_geom.fileio import read_image, read_json
    from hmdo_geom.rig import load_rig

    rig = load_rig(case["rig"])
    assert max(c.size_wh[0] for c in rig) == 256
    full = _run(case, "seq_256", None)
    half = _run(case, "seq_128", 128)
    # masks at the working size (the segmentation report says so), overlays drawn at it over the image
    assert read_json(half / "masks" / "segmentation.json")["scale"] == 0.5
    for cam in rig:
        for k in range(N_FRAMES):
            assert read_image(half / "masks" / cam.name / f"{k:06d}.png", unchanged=True).shape == (96, 128)
    over = sorted((half / "overlays" / "pose").glob("*/*.png"))
    assert over and read_image(over[0]).shape == (96, 128, 3) and read_image(over[0]).max() > 0
    # the picture under each overlay (kept from the masks stage, not decoded again) is that view's image at the
    # working size: the pixels neither mask nor silhouette cover are its halves exactly (another view's or
    # frame's image, or a full-size one cropped, would differ over most of the frame)
    from hmdo_geom.dataset import read_session
    from hmdo_geom.segment.resample import working_image

    session = read_session(case["session"])
    for path in over:
        k, cam = int(path.stem), path.parent.name
        img, mask = read_image(path), read_image(half / "masks" / cam / path.name, unchanged=True) > 127
        plain = ~mask & (img != (0, 0, 0)).any(axis=-1) & ~(img == (220, 0, 0)).all(axis=-1)
        expect = (working_image(session.image(cam, k), 0.5) * 0.5).astype(np.uint8)
        assert plain.mean() > 0.5 and (img[plain] == expect[plain]).all(), path
    assert read_json(half / "manifest.json")["provenance"]["config"]["working_width"] == 128
    assert (half / "reports" / "deform.json").is_file()
    # the poses agree to within about a working pixel at the object (fx / 2 of the half-size rig: 2.3 mm at
    # 0.9 m) and a few degrees: at 128×96 the doll is ~30 px wide; a wrong pose (another orientation, a
    # flipped doll) is off by centimetres or tens of degrees
    depth = float(np.median([c.world_to_cam(_poses(full)[0][1][None])[0, 2] for c in rig]))
    px_m = depth / (rig.cameras[0].K[0, 0] / 2)
    for k, (R, t) in _poses(full).items():
        Rh, th = _poses(half)[k]
        ang = np.degrees(np.arccos(np.clip((np.trace(R.T @ Rh) - 1) / 2, -1, 1)))
        assert np.linalg.norm(th - t) < 1.5 * px_m and ang < 5.0, (k, np.linalg.norm(th - t), px_m, ang)


def test_working_width_leaves_smaller_images_alone_and_is_checked(case):
    from hmdo_geom.pipeline import ReconstructOptions, check_inputs

    opts = ReconstructOptions(keypoints=case["keypoints"], segment="classical")
    assert opts.working_width == 512
    inputs = check_inputs(case["session"], case["rig"], case["template"], opts)
    assert inputs.scale == 1.0 and inputs.working_rig is inputs.rig
    with pytest.raises(ValueError, match="working_width"):
        ReconstructOptions(keypoints=case["keypoints"], working_width=0)


def test_segment_session_hands_out_each_working_image_once(case, tmp_path):
    """``on_image`` gets every segmented view's image at the working size, the very pixels segmented (the area
    average of the decoded image: ``read_image(size_wh=...)`` resizes before the RGB reorder), once each."""
    from hmdo_geom.dataset import read_session
    from hmdo_geom.fileio import image_size, read_image
    from hmdo_geom.segment.resample import working_image
    from hmdo_geom.segment.session import segment_session

    session = read_session(case["session"])
    got: dict = {}

    def keep(cam, f, image):
        assert (cam, f) not in got
        got[(cam, f)] = image

    segment_session(case["session"], out=tmp_path / "masks", frames=[0, 1], template=case["template"], scale=0.5,
                    on_image=keep)
    assert set(got) == {(c, f) for c in session.camera_names for f in (0, 1)}
    for (cam, f), image in got.items():
        full = session.image(cam, f)
        assert image.shape == (full.shape[0] // 2, full.shape[1] // 2, 3)
        assert np.array_equal(image, working_image(full, 0.5)), (cam, f)
    path = session.frames[session.camera_names[0]][0]
    assert image_size(path) == (full.shape[1], full.shape[0])
    assert np.array_equal(read_image(path, size_wh=image_size(path)), read_image(path))

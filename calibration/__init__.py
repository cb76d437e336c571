"""Multi-camera rig calibration: boards, detection, intrinsics, extrinsics, global bundle adjustment,
a feature-based path, diagnostics and format converters (rig.json ↔ EasyMocap ↔ COLMAP text)."""

"""Motion files by extension: .npz (joints + fps), .pkl (AIST++ layout), .bvh, .glb.

`load_motion(path)` and `save_motion(path, motion)` are the one place the project
reads and writes motion files; `midget convert`, generation and recording use them.
A recording's directory reads as its ``session.npz`` (app/recorder.py writes it).

- .npz: ``joints`` (T, 24, 3) float32 y-up metres, ``fps``; optional ``codes_up``,
  ``codes_down``, ``rotations`` (T, 24, 3, 3). Read without pickle.
- .pkl: the AIST++ layout (``smpl_poses`` (T, 72), ``smpl_trans`` (T, 3) metres,
  ``smpl_scaling`` [1.0], ``smpl_loss``) at 60 fps. Written with protocol 4 so the
  reference tools read it.
- .bvh: written as the SMPL-24 skeleton (`tpose`: its rest the exact humanoid T-pose, for
  T-pose rigs); read as SMPL when the joint names are SMPL's, otherwise retargeted by name
  (CMU/Daz table).
- .glb: a glTF animation (midget/gltf.py) on SMPL's skeleton, or with `avatar` on that
  avatar's own; read back when it is on SMPL's.

The rotations written to .pkl and .bvh are the motion's own (`Motion.rotations`, a
model that poses a skeleton: twist and leaf rotations included, no IK) when it has them
and is written at its own frame rate; otherwise they come from IK of the joints (no twist).
"""

from __future__ import annotations

import os
import pickle
import zipfile
from pathlib import Path

import numpy as np
import torch

from midget import gltf
from midget import skeleton as sk
from midget.data import aistpp, bvh
from midget.errors import MidgetError
from midget.motion import Motion, resample

FORMATS = (".npz", ".pkl", ".bvh", ".glb")
SESSION_NPZ = "session.npz"     # what a finished recording's directory holds (app/recorder.py)


def _format(path: Path) -> str:
    ext = path.suffix.lower()
    if ext not in FORMATS:
        raise MidgetError(f"{path}: unknown motion format {ext or '(no extension)'!r}; use {', '.join(FORMATS)}")
    return ext


def load_motion(path) -> Motion:
    path = Path(path)
    if path.is_dir():
        if not (path / SESSION_NPZ).is_file():
            hint = (f"; rebuild it with `midget recover {path}`" if (path / "manifest.json").is_file()
                    else " (not a recording's directory)")
            raise MidgetError(f"{path}: no {SESSION_NPZ}{hint}")
        path = path / SESSION_NPZ
    ext = _format(path)
    if not path.is_file():
        raise MidgetError(f"{path}: no such file")
    if ext == ".pkl":
        seq = aistpp.load_motion_pkl(path)
        return Motion(joints=seq.joints, fps=aistpp.FPS)
    if ext == ".glb":
        return gltf.load_glb(path)
    if ext == ".bvh":
        b = bvh.read_bvh(path)
        joints = bvh.smpl_joints(b) if bvh.is_smpl(b) else bvh.retarget_to_smpl(b, fps=None)
        return Motion(joints=joints, fps=b.fps)
    try:
        with np.load(path, allow_pickle=False) as z:
            if "joints" not in z:
                raise MidgetError(f"{path}: no 'joints' array (keys: {', '.join(z.files) or 'none'})")
            joints = z["joints"].astype(np.float32)
            fps = float(z["fps"]) if "fps" in z else 60.0
            codes = {k: z[k] for k in ("codes_up", "codes_down") if k in z}
            rotations = z["rotations"].astype(np.float32) if "rotations" in z else None
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise MidgetError(f"{path}: not a readable .npz ({exc})") from None
    if joints.ndim not in (3, 4) or joints.shape[-2:] != (24, 3):
        raise MidgetError(f"{path}: joints have shape {joints.shape}, expected (T, 24, 3)")
    if not np.isfinite(joints).all():
        raise MidgetError(f"{path}: NaN or Inf in joints")
    if rotations is not None and rotations.shape != joints.shape[:-1] + (3, 3):
        raise MidgetError(f"{path}: rotations have shape {rotations.shape}, expected {joints.shape[:-1] + (3, 3)}")
    return Motion(joints=joints, fps=fps, rotations=rotations, **codes)


def save_motion(path, motion: Motion, fps: float | None = None, tpose: bool = False, avatar=None) -> Path:
    """Write a motion; `fps` resamples first. `tpose`: a .bvh's rest is the exact T-pose;
    `avatar` (a midget.avatar.Avatar): a .glb on that avatar's skeleton. Returns the path."""
    path = Path(path)
    ext = _format(path)
    if tpose and ext != ".bvh":
        raise MidgetError(f"{path}: a T-pose rest is a BVH option (a .glb's rest is the T-pose already)")
    if avatar is not None and ext != ".glb":
        raise MidgetError(f"{path}: a dance on an avatar's skeleton is written as .glb")
    joints = np.asarray(motion.joints, dtype=np.float32)
    rotations = motion.rotations            # the pose's own rotations: written as they are
    src_fps = motion.fps
    if ext == ".pkl" and (fps or src_fps) != aistpp.FPS:
        fps = aistpp.FPS  # the AIST++ layout is 60 fps by definition
    if fps and fps != src_fps:
        joints, src_fps, rotations = resample(joints, src_fps, fps), fps, None   # resampled joints: IK
    if joints.ndim != 3:
        raise MidgetError(f"{path}: one dancer per {ext} file (joints {joints.shape})")
    if not path.parent.is_dir():
        raise MidgetError(f"{path.parent}: output directory does not exist")
    part = path.with_name(f".{path.name}.part")   # renamed when whole: no half-written file
    try:
        if ext == ".npz":
            extra = {k: getattr(motion, k) for k in ("codes_up", "codes_down") if getattr(motion, k) is not None}
            if rotations is not None:
                extra["rotations"] = np.asarray(rotations, dtype=np.float32)
            with open(part, "wb") as f:
                np.savez(f, joints=joints, fps=np.float64(src_fps), **extra)
        elif ext == ".pkl":
            if rotations is not None:
                aa = sk.matrix_to_axis_angle(torch.as_tensor(np.asarray(rotations, np.float64)))   # (T, 24, 3)
                poses, trans = aa.reshape(len(aa), -1).numpy(), joints[:, 0].astype(np.float64)
            else:
                poses, trans = sk.joints_to_smpl(joints.astype(np.float64))
            data = {"smpl_poses": poses, "smpl_trans": trans, "smpl_scaling": np.array([1.0]),
                    "smpl_loss": np.float64(0.0)}
            with open(part, "wb") as f:
                pickle.dump(data, f, protocol=4)
        elif ext == ".glb":
            gltf.save_glb(part, Motion(joints, src_fps, rotations=rotations), avatar)
        elif rotations is not None:
            bvh.write_bvh(part, bvh.from_smpl(rotations, joints[:, 0], src_fps, tpose))
        else:
            bvh.write_bvh(part, bvh.joints_to_bvh(joints, src_fps, tpose))
        os.replace(part, path)
    except OSError as exc:
        part.unlink(missing_ok=True)
        raise MidgetError(f"{path}: cannot write ({exc.strerror})") from None
    except MidgetError as exc:   # a writer's own message names the scratch file
        part.unlink(missing_ok=True)
        raise MidgetError(str(exc).replace(str(part), str(path))) from None
    except BaseException:
        part.unlink(missing_ok=True)
        raise
    return path

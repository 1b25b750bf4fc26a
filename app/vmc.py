"""Avatar streaming: the VMC protocol (VSeeFace, Warudo, EVMC4U, VMC4B) and plain OSC.

VMC (OSC over UDP, facts.md §6): one bundle per rendered frame holding
``/VMC/Ext/T (time)``, ``/VMC/Ext/OK (1)``, ``/VMC/Ext/Root/Pos ("root", p, q)`` and
``/VMC/Ext/Bone/Pos (bone, p, q)`` for ``Hips`` and every other bone of the layout, with Unity
HumanBodyBones names, laid out the way VirtualMotionCapture sends them and EVMC4U applies
them (the root's pose to the avatar's root transform, whose origin is at its feet; each
bone's pose as that bone's local position and rotation):

- Root: position = the dancer's origin on the floor, the pelvis's horizontal position at
  the floor's height; the floor (``floor``, default y = 0, where the project's poses stand:
  a planted toe joint rests on it) is sent as the receiver's y = 0. Rotation = identity. The
  body's rotation travels with ``Hips``, as VirtualMotionCapture's does, so a receiver told to
  ignore the root's rotation still turns the dancer, and one told to ignore the root's
  position dances it in place.
- Hips: local position = the pelvis above that origin (0, pelvis height - floor, 0);
  local rotation = the hips' world rotation.
- Every other bone: local position = its offset from its parent at rest, local rotation =
  its rotation relative to its parent.

Rest (`rest`), what the rotations are relative to:
- ``"tpose"`` (the default): the exact humanoid T-pose (midget/humanoid.py), the identity of a
  normalised humanoid (VRM, Unity's HumanBodyBones): on such an avatar every bone points
  along the dancer's (limbs and torso along their bones, hips along the hip line, feet along
  their soles), with the dancer's twist. The bones are `humanoid.VMC_DEFAULT`'s (no
  UpperChest: a receiver drops a bone its avatar lacks, and most avatars have none; its turn
  goes to the chest and neck instead); positions are that T-pose's with SMPL's bone lengths,
  the hips at the dancer's height (a receiver scales them to its avatar's legs).
- an avatar's bind pose (`midget.humanoid.AvatarRest`, what ``--avatar FILE`` loads): the
  rotations that put that avatar's own bind pose onto the dancer's bone directions (its bind
  pose is rarely the exact T-pose: Godette's arms hang 4 degrees, its legs splay 10), for
  its bones, with its bind offsets, and the root's path and hips height scaled to its legs
  (`AvatarRest.scale`), so its planted feet stay on the floor: the preview's pose, exactly.
- ``"smpl"``: relative to SMPL's rest pose, SMPL's 22 bones and offsets: for a receiver
  whose avatar is SMPL's own skeleton (an SMPL rig in Blender through VMC4B).

Rotations: a rigged model (`vqvae.pose = "rotations"`) gives its own local rotations with
its joints (the joints are their forward kinematics): twist and leaf rotations (head, wrists,
feet) come from them. A "joints" model's joints go through the project's IK (no twist; a
leaf gets its parent's orientation).

Frame: Unity is left-handed, +Y up, +Z forward, +X right, and a humanoid avatar at rest faces
+Z with its left hand at -X. SMPL's right-handed frame faces +z with its left side at +x, so
the conversion is the x reflection: positions (x, y, z) -> (-x, y, z), quaternions (w, x, y,
z) -> Unity's (x, -y, -z, w). (A z reflection would keep the dancer's left at +X and turn it
to face -Z: on a receiver that takes bone positions, its legs would swap sides.)

Plain OSC (for TouchDesigner, Resolume and similar patches), one bundle per frame:
- ``/midget/dancer/{k}/joints`` 72 floats: the 24 SMPL joints' x y z, metres, y-up
- ``/midget/bpm`` float, ``/midget/beat`` int 1 on frames where a beat falls,
  ``/midget/phase`` float in [0, 1) (beat phase)

Sending never blocks: the socket is non-blocking and a send that would block or fails
is dropped and counted (`errors`).
"""

from __future__ import annotations

import ipaddress
import socket

import numpy as np
import torch
from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
from pythonosc.osc_message_builder import OscMessageBuilder

from midget import humanoid as hu
from midget import skeleton as sk
from midget.errors import MidgetError

DEFAULT_VMC = "127.0.0.1:39539"
FLOOR_Y = 0.0                      # the floor the project's poses stand on (metres, y-up)
IDENTITY_UNITY = (0.0, 0.0, 0.0, 1.0)

# SMPL joint -> Unity HumanBodyBones (the SMPL hand joints 22/23 have no humanoid bone): rest "smpl"
SMPL_TO_UNITY = {
    "pelvis": "Hips", "spine1": "Spine", "spine2": "Chest", "spine3": "UpperChest",
    "neck": "Neck", "head": "Head",
    "left_hip": "LeftUpperLeg", "left_knee": "LeftLowerLeg", "left_ankle": "LeftFoot", "left_foot": "LeftToes",
    "right_hip": "RightUpperLeg", "right_knee": "RightLowerLeg", "right_ankle": "RightFoot",
    "right_foot": "RightToes",
    "left_collar": "LeftShoulder", "left_shoulder": "LeftUpperArm", "left_elbow": "LeftLowerArm",
    "left_wrist": "LeftHand",
    "right_collar": "RightShoulder", "right_shoulder": "RightUpperArm", "right_elbow": "RightLowerArm",
    "right_wrist": "RightHand",
}
BONES = tuple((sk.JOINT_NAMES.index(j), b) for j, b in SMPL_TO_UNITY.items() if j != "pelvis")


def parse_address(spec: str, default_port: int) -> tuple[str, int]:
    """`HOST:PORT` or `HOST` -> (ip, port); a clear one-line error otherwise."""
    host, sep, port_s = spec.rpartition(":")
    if not sep:
        host, port_s = spec, str(default_port)
    host = host.strip("[]")
    try:
        port = int(port_s)
    except ValueError:
        raise MidgetError(f"{spec!r}: port must be a number") from None
    if not 0 < port < 65536:
        raise MidgetError(f"{spec!r}: port must be 1-65535")
    if not host:
        raise MidgetError(f"{spec!r}: missing host")
    try:
        ipaddress.ip_address(host)
        return host, port
    except ValueError:
        pass
    try:
        info = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError):
        raise MidgetError(f"{spec!r}: host {host!r} does not resolve") from None
    return info[0][4][0], port


def to_unity_position(p: np.ndarray) -> np.ndarray:
    """SMPL's right-handed frame (facing +z, left at +x) -> Unity's (facing +Z, left at -X)."""
    p = np.asarray(p)
    return np.stack([-p[..., 0], p[..., 1], p[..., 2]], -1)


def to_unity_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """(w, x, y, z) right-handed -> Unity's (x, y, z, w) left-handed, through the x
    reflection: (x, -y, -z, w)."""
    w, x, y, z = np.moveaxis(np.asarray(q_wxyz), -1, 0)
    return np.stack([x, -y, -z, w], -1)


REST_TPOSE, REST_SMPL = "tpose", "smpl"


def _check_rotations(rotations) -> np.ndarray | None:
    if rotations is None:
        return None
    rotations = np.asarray(rotations, dtype=np.float64)
    if rotations.shape != (sk.NUM_JOINTS, 3, 3):
        raise MidgetError(f"VMC pose: rotations have shape {rotations.shape}, expected (24, 3, 3)")
    return rotations


def vmc_pose(joints: np.ndarray, floor: float = FLOOR_Y, rotations: np.ndarray | None = None,
             rest=REST_TPOSE) -> tuple[np.ndarray, list[tuple[str, np.ndarray, np.ndarray]]]:
    """One frame as VMC sends it, in SMPL's right-handed frame: (the root's position (3,), the
    bones [(Unity name, local position (3,), local rotation (3, 3))], Hips first, parents
    before children). Joints (24, 3), right-handed y-up, standing on y = `floor`; `rotations`
    (24, 3, 3), a rigged model's local rotations (else IK); `rest` as the module says. The
    floor becomes the receiver's y = 0: the root is the pelvis's (x, 0, z), the hips lie
    (0, pelvis height - floor, 0) above it (both scaled to an avatar's legs)."""
    joints = np.asarray(joints, dtype=np.float64)
    if joints.shape != (sk.NUM_JOINTS, 3):
        raise MidgetError(f"VMC pose: joints have shape {joints.shape}, expected (24, 3)")
    rotations = _check_rotations(rotations)
    standing = joints - [0.0, floor, 0.0]
    pelvis = standing[0]
    if rest == REST_SMPL:
        rot = hu.smpl_rotations(standing, rotations)                                     # (24, 3, 3)
        bones = [("Hips", np.array([0.0, pelvis[1], 0.0]), rot[0])]
        bones += [(name, sk.OFFSETS[j], rot[j]) for j, name in BONES]
        return np.array([pelvis[0], 0.0, pelvis[2]]), bones
    if rest == REST_TPOSE:
        layout, scale = hu.VMC_DEFAULT, 1.0
        world = hu.humanoid_world(standing, rotations, layout)                          # (B, 3, 3)
        offsets = hu.layout_offsets(layout)
    elif isinstance(rest, hu.AvatarRest):
        layout, scale = rest.layout, rest.scale
        world = hu.avatar_world(hu.humanoid_world(standing, rotations, layout), rest)   # (B, 3, 3)
        offsets = rest.offsets()
    else:
        raise MidgetError(f"VMC rest {rest!r}: expected {REST_TPOSE}, {REST_SMPL} or an avatar")
    local = hu.local_rotations(world, layout)                                            # (B, 3, 3)
    bones = [(hu.UNITY[b], offsets[i], local[i]) for i, b in enumerate(layout.bones)]
    bones[0] = ("Hips", np.array([0.0, scale * pelvis[1], 0.0]), local[0])
    return np.array([scale * pelvis[0], 0.0, scale * pelvis[2]]), bones


def _msg(address: str, *args) -> OscMessageBuilder:
    m = OscMessageBuilder(address=address)
    for a in args:
        m.add_arg(a)
    return m.build()


class _UdpSender:
    def __init__(self, spec: str, default_port: int):
        self.host, self.port = parse_address(spec, default_port)
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sent = 0
        self.errors = 0

    def send(self, bundle) -> None:
        try:
            self.sock.sendto(bundle.dgram, (self.host, self.port))
            self.sent += 1
        except OSError:  # would block, unreachable, ...: drop it, never stall the frame
            self.errors += 1

    def close(self) -> None:
        self.sock.close()


class VMCSender(_UdpSender):
    """Sends one VMC bundle per frame for one dancer (layout in the module doc); `floor` is
    the height (y, metres) the poses stand on, `rest` what the rotations are relative to
    ("tpose", "smpl" or an avatar's `AvatarRest`). A frame's `rotations` (24, 3, 3), a rigged
    model's, give the twist; without them the rotations come from IK of the joints."""

    def __init__(self, spec: str = DEFAULT_VMC, floor: float = FLOOR_Y, rest=REST_TPOSE):
        super().__init__(spec, 39539)
        self.floor = float(floor)
        self.rest = rest

    def bundle(self, joints: np.ndarray, t: float, rotations: np.ndarray | None = None):
        root, bones = vmc_pose(joints, self.floor, rotations, self.rest)
        b = OscBundleBuilder(IMMEDIATELY)
        b.add_content(_msg("/VMC/Ext/T", float(t)))
        b.add_content(_msg("/VMC/Ext/OK", 1))
        b.add_content(_msg("/VMC/Ext/Root/Pos", "root", *map(float, to_unity_position(root)), *IDENTITY_UNITY))
        quats = to_unity_quat(sk.matrix_to_quat(torch.as_tensor(np.stack([r for _, _, r in bones]))).numpy())
        for (name, pos, _), q in zip(bones, quats):
            b.add_content(_msg("/VMC/Ext/Bone/Pos", name, *map(float, to_unity_position(pos)), *map(float, q)))
        return b.build()

    def send_pose(self, joints: np.ndarray, t: float, rotations: np.ndarray | None = None) -> None:
        self.send(self.bundle(joints, t, rotations))


class OSCSender(_UdpSender):
    """Sends joint positions and beat information as plain OSC, all dancers in one bundle."""

    def __init__(self, spec: str):
        super().__init__(spec, 7000)

    def bundle(self, dancers: list[np.ndarray], bpm: float, beat: bool, phase: float):
        b = OscBundleBuilder(IMMEDIATELY)
        for k, joints in enumerate(dancers):
            b.add_content(_msg(f"/midget/dancer/{k}/joints", *map(float, np.asarray(joints).reshape(-1))))
        b.add_content(_msg("/midget/bpm", float(bpm)))
        b.add_content(_msg("/midget/beat", int(beat)))
        b.add_content(_msg("/midget/phase", float(phase)))
        return b.build()

    def send_frame(self, dancers: list[np.ndarray], bpm: float, beat: bool, phase: float) -> None:
        self.send(self.bundle(dancers, bpm, beat, phase))

"""Avatar streaming: the VMC protocol (VSeeFace, Warudo, EVMC4U, VMC4B) and plain OSC.

VMC (OSC over UDP, facts.md §6): one bundle per rendered frame holding
``/VMC/Ext/T (time)``, ``/VMC/Ext/OK (1)``, ``/VMC/Ext/Root/Pos ("root", p, q)`` and
``/VMC/Ext/Bone/Pos (bone, p, q)`` for ``Hips`` and every other mapped bone, with Unity
HumanBodyBones names, laid out the way VirtualMotionCapture sends them and EVMC4U applies
them (the root's pose to the avatar's root transform, whose origin is at its feet; each
bone's pose as that bone's local position and rotation):

- Root: position = the dancer's origin on the floor, the pelvis's horizontal position at
  the floor's height; the floor (``floor``, default y = 0, where the project's poses stand:
  a planted toe joint rests on it) is sent as the receiver's y = 0. Rotation = identity. The body's rotation travels with ``Hips``,
  as VirtualMotionCapture's does, so a receiver told to ignore the root's rotation still
  turns the dancer, and one told to ignore the root's position dances it in place.
- Hips: local position = the pelvis above that origin (0, pelvis height - floor, 0);
  local rotation = the pelvis's world rotation.
- Every other bone: local position = its SMPL rest offset from its parent, local rotation
  = its rotation relative to its parent.

Rotations: a rigged model (`vqvae.pose = "rotations"`) gives its own local rotations with
its joints (the joints are their forward kinematics): those are sent as they are, twist and
leaf rotations (head, wrists, feet) included, with no IK. A "joints" model's joints go
through the project's IK (no twist; a leaf gets its parent's orientation). Both are local
rotations relative to SMPL's rest pose, the pelvis's being its world rotation, so both take
the conversions below.

Rest pose: a bone's rotation is relative to SMPL's rest pose (every local rotation the
identity), which is what a humanoid's normalised rig has at its T-pose (arms straight out
along x, legs straight down). SMPL's rest is a T-pose but not an exact one: against the
humanoid's, the upper arms point 6-8 degrees lower and further back, the forearms 2-3
degrees, the clavicles 22-23 degrees, the thighs 6.5 and shins 5.4 degrees off vertical,
the spine's segments zig-zag about the vertical (pelvis to spine1 17 degrees back, to
spine2 11 forward, spine3 to neck 10 back), the neck-to-head bone leans 30 degrees forward
and the feet point forward and 29-31 degrees down. On an avatar whose T-pose is the exact one, each bone lands that far
from the sent pose's direction; with SMPL's offsets as the avatar's bones (`humanoid` in
tests/test_vmc.py plays such a receiver) the sent pose is reproduced exactly.

Unity is left-handed y-up: positions go out as (x, y, -z) and quaternions as (-x, -y, z, w).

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

from midget import skeleton as sk
from midget.errors import MidgetError

DEFAULT_VMC = "127.0.0.1:39539"
FLOOR_Y = 0.0                      # the floor the project's poses stand on (metres, y-up)
IDENTITY_UNITY = (0.0, 0.0, 0.0, 1.0)

# SMPL joint -> Unity HumanBodyBones (the SMPL hand joints 22/23 have no humanoid bone)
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
    return np.stack([p[..., 0], p[..., 1], -p[..., 2]], -1)


def to_unity_quat(q_wxyz: np.ndarray) -> np.ndarray:
    """(w, x, y, z) right-handed -> Unity's (x, y, z, w) left-handed: (-x, -y, z, w)."""
    w, x, y, z = np.moveaxis(q_wxyz, -1, 0)
    return np.stack([-x, -y, z, w], -1)


def pose_quaternions(joints: np.ndarray, rotations: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Joints (24, 3) -> (local quaternions (24, 4) wxyz, root position (3,)): of `rotations`
    (24, 3, 3), a rigged model's own local rotations of this pose, when given; else via IK."""
    joints = np.asarray(joints, dtype=np.float64)
    if rotations is None:
        rot, root = sk.ik(torch.as_tensor(joints))                          # (24, 3, 3), (3,)
        return sk.matrix_to_quat(rot).numpy(), root.numpy()
    rotations = np.asarray(rotations)
    if rotations.shape != (sk.NUM_JOINTS, 3, 3):
        raise MidgetError(f"VMC pose: rotations have shape {rotations.shape}, expected (24, 3, 3)")
    quats = sk.matrix_to_quat(torch.as_tensor(rotations, dtype=torch.float64))   # (24, 4)
    return quats.numpy(), joints[0] - sk.OFFSETS[0]


def vmc_pose(joints: np.ndarray, floor: float = FLOOR_Y,
             rotations: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joints (24, 3), right-handed y-up, standing on y = `floor` (and, from a rigged model,
    their local rotations (24, 3, 3)) -> (root position (3,), Hips local position (3,), local
    quaternions (24, 4) wxyz with the pelvis's world rotation first), all right-handed. The
    floor becomes the receiver's y = 0: the root is the pelvis's (x, 0, z), the hips are
    (0, pelvis height - floor, 0) above it; the root's rotation is the identity."""
    quats, _ = pose_quaternions(joints, rotations)
    pelvis = np.asarray(joints, dtype=np.float64)[0]
    return np.array([pelvis[0], 0.0, pelvis[2]]), np.array([0.0, pelvis[1] - floor, 0.0]), quats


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
    the height (y, metres) the poses stand on. A frame's `rotations` (24, 3, 3), a rigged
    model's, are sent as they are; without them the rotations come from IK of the joints."""

    def __init__(self, spec: str = DEFAULT_VMC, floor: float = FLOOR_Y):
        super().__init__(spec, 39539)
        self.floor = float(floor)

    def bundle(self, joints: np.ndarray, t: float, rotations: np.ndarray | None = None):
        root, hips, quats = vmc_pose(joints, self.floor, rotations)
        qu = to_unity_quat(quats)
        b = OscBundleBuilder(IMMEDIATELY)
        b.add_content(_msg("/VMC/Ext/T", float(t)))
        b.add_content(_msg("/VMC/Ext/OK", 1))
        b.add_content(_msg("/VMC/Ext/Root/Pos", "root", *map(float, to_unity_position(root)), *IDENTITY_UNITY))
        b.add_content(_msg("/VMC/Ext/Bone/Pos", "Hips", *map(float, to_unity_position(hips)), *map(float, qu[0])))
        for j, bone in BONES:
            p = to_unity_position(sk.OFFSETS[j])
            b.add_content(_msg("/VMC/Ext/Bone/Pos", bone, *map(float, p), *map(float, qu[j])))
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

import threading

import numpy as np
import pytest
import torch
from pythonosc.dispatcher import Dispatcher
from pythonosc.osc_server import BlockingOSCUDPServer

from app import vmc
from midget import skeleton as sk
from midget.errors import MidgetError


def known_pose():
    """A pose whose local rotations IK recovers exactly: a root turn and swings
    perpendicular to the bones (twist about a bone is not observable)."""
    rot = torch.eye(3, dtype=torch.float64).repeat(24, 1, 1)
    rot[0] = sk.axis_angle_to_matrix(torch.tensor([0.0, np.radians(30), 0.0], dtype=torch.float64))
    for j, child, angle in ((16, 18, -1.0), (4, 7, 0.8)):
        off = sk.OFFSETS[child] / np.linalg.norm(sk.OFFSETS[child])
        axis = np.cross(off, [0.0, 0.0, 1.0])
        axis /= np.linalg.norm(axis)
        rot[j] = sk.axis_angle_to_matrix(torch.as_tensor(axis * angle))
    root = torch.tensor([0.5, 0.9, -0.2], dtype=torch.float64)
    return sk.fk(rot[None], root[None])[0].numpy(), rot.numpy(), root.numpy()


@pytest.fixture
def server():
    got = []
    d = Dispatcher()
    d.set_default_handler(lambda addr, *args: got.append((addr, args)))
    srv = BlockingOSCUDPServer(("127.0.0.1", 0), d)
    srv.timeout = 2.0
    yield srv, got
    srv.server_close()


def receive_one(srv):
    t = threading.Thread(target=srv.handle_request)
    t.start()
    return t


def test_vmc_bundle_reaches_a_local_receiver(server):
    srv, got = server
    joints, rot, root = known_pose()
    sender = vmc.VMCSender(f"127.0.0.1:{srv.server_address[1]}")
    t = receive_one(srv)
    sender.send_pose(joints, t=1.25)
    t.join()
    addrs = [a for a, _ in got]
    assert addrs[:3] == ["/VMC/Ext/T", "/VMC/Ext/OK", "/VMC/Ext/Root/Pos"]
    assert got[0][1] == (1.25,) and got[1][1] == (1,)
    bones = {args[0]: args[1:] for a, args in got if a == "/VMC/Ext/Bone/Pos"}
    assert set(bones) == {b for _, b in vmc.BONES} and len(bones) == 21
    assert all(isinstance(v, float) for args in bones.values() for v in args)
    name, *vals = got[2][1]
    assert name == "root"
    np.testing.assert_allclose(vals[:3], [root[0], root[1], -root[2]], atol=1e-6)

    def back(q_unity):  # Unity (x, y, z, w) left-handed -> right-handed matrix
        x, y, z, w = q_unity
        return sk.quat_to_matrix(torch.tensor([w, -x, -y, z], dtype=torch.float64)).numpy()

    np.testing.assert_allclose(back(vals[3:]), rot[0], atol=1e-5)
    np.testing.assert_allclose(back(bones["LeftUpperArm"][3:]), rot[16], atol=1e-5)
    np.testing.assert_allclose(back(bones["LeftLowerLeg"][3:]), rot[4], atol=1e-5)
    np.testing.assert_allclose(back(bones["Head"][3:]), np.eye(3), atol=1e-5)
    assert sender.sent == 1 and sender.errors == 0


def test_plain_osc_frame(server):
    srv, got = server
    joints, _, _ = known_pose()
    sender = vmc.OSCSender(f"127.0.0.1:{srv.server_address[1]}")
    t = receive_one(srv)
    sender.send_frame([joints, joints + 1], bpm=124.0, beat=True, phase=0.25)
    t.join()
    d = dict(got)
    np.testing.assert_allclose(d["/midget/dancer/1/joints"], (joints + 1).reshape(-1), atol=1e-6)
    assert d["/midget/bpm"] == (124.0,) and d["/midget/beat"] == (1,) and d["/midget/phase"] == (0.25,)


def test_unity_conversion_preserves_rotation_action():
    # rotating a vector in the right-handed frame then flipping z equals flipping then
    # applying the converted quaternion in the left-handed frame
    q = sk.axis_angle_to_quat(torch.tensor([0.3, -0.7, 0.5], dtype=torch.float64)).numpy()
    v = np.array([0.2, 0.5, -0.9])
    r = sk.quat_to_matrix(torch.as_tensor(q)).numpy()
    x, y, z, w = vmc.to_unity_quat(q)
    # a left-handed quaternion acts with the same formula on left-handed coordinates
    ru = sk.quat_to_matrix(torch.tensor([w, x, y, z])).numpy()
    np.testing.assert_allclose(ru @ vmc.to_unity_position(v), vmc.to_unity_position(r @ v), atol=1e-12)


@pytest.mark.parametrize("spec,match", [
    ("127.0.0.1:notaport", "port must be a number"),
    ("127.0.0.1:70000", "port must be 1-65535"),
    (":9000", "missing host"),
    ("no-such-host.invalid:9000", "does not resolve"),
])
def test_bad_hosts_are_refused(spec, match):
    with pytest.raises(MidgetError, match=match):
        vmc.parse_address(spec, 39539)


def test_address_defaults():
    assert vmc.parse_address("127.0.0.1", 39539) == ("127.0.0.1", 39539)
    assert vmc.parse_address("localhost:39540", 39539)[1] == 39540

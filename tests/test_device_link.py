"""EndEffector over pyserial URLs: sim://, loop://, socket://; replay, retries, persistence."""

from __future__ import annotations

import socket
import socketserver
import threading

import pytest

from leafkit.device import EndEffector, steps_per_hole
from leafkit.device import protocol as P
from leafkit.device.firmware_sim import FirmwareConfig, SimDevice
from leafkit.errors import DeviceError, InvalidParameter


def test_steps_per_hole_from_the_thesis():
    assert steps_per_hole(20, 1.8) == 10  # 360 / 20 holes = 18 deg; 18 / 1.8 = 10 full steps
    assert steps_per_hole(20, 1.8, microsteps=16) == 160
    assert steps_per_hole(8, 1.8) == 25
    with pytest.raises(InvalidParameter, match="whole number of steps"):
        steps_per_hole(7, 1.8)
    with pytest.raises(InvalidParameter, match="holes"):
        steps_per_hole(40, 1.8)


def test_hello_reports_the_derived_geometry():
    ee = EndEffector("sim://")
    assert ee.holes == 20 and int(ee.info["sph"]) == FirmwareConfig().steps_per_hole == 10
    ee8 = EndEffector("sim://?holes=8")
    assert ee8.holes == 8 and int(ee8.info["sph"]) == 25


def test_a_repeated_sequence_number_is_answered_again_not_run_again():
    ee = EndEffector("sim://")
    ee.home()
    ee.wait(1.0)
    first = ee.sample(1)
    assert first.ok and first.int("punched") == 1
    world = ee.port.sim.world
    line = P.encode_command(ee._seq, "SAMPLE", 1)  # the very same frame again, three times
    for _ in range(3):
        ee.port.write(line)
        again = next(r for r in ee._lines(ee.now() + 1.0) if r.seq == ee._seq)
        assert again == first
    assert world.discs[:3] == [1, 0, 0] and ee.status().hole == 2


def test_the_tray_position_survives_host_processes(tmp_path):
    url = f"sim://?state={tmp_path / 'dev.json'}"
    ee = EndEffector(url)
    ee.home()
    for h in (1, 2, 3):
        ee.wait(0.5)
        assert ee.sample(h).ok
    ee.close()
    again = EndEffector(url)  # a new host process would do the same
    st = again.status()
    assert (st.hole, st.filled, st.homed, st.boots) == (4, 0b111, False, 2)
    assert again._seq >= 4  # the host continues after the device's last kept sequence number


def test_silent_device_gives_a_clear_error():
    with pytest.raises(DeviceError, match=r"loop://.*did not answer HELLO after 3 tries"):
        EndEffector("loop://", timeout=0.05, retries=2)  # loop:// echoes our own lines: never a reply


def test_a_hopeless_link_gives_up_with_the_reason():
    with pytest.raises(DeviceError, match="did not answer HELLO"):
        EndEffector("sim://?faults=lost:1.0", retries=3)


def test_bad_sim_options_are_named():
    with pytest.raises(InvalidParameter, match="colour"):
        EndEffector("sim://?colour=red")
    with pytest.raises(InvalidParameter, match="faults item"):
        EndEffector("sim://?faults=lost")
    with pytest.raises(InvalidParameter, match="toaster"):
        EndEffector("sim://toaster")


def test_refusals_raise_with_the_code():
    from leafkit.device.link import DeviceRefused

    ee = EndEffector("sim://")
    with pytest.raises(DeviceRefused, match="NOT_HOMED") as e:
        ee.ok("PUNCH", 1)
    assert e.value.code == P.ErrorCode.NOT_HOMED


class _SimTCP(socketserver.BaseRequestHandler):
    """A simulated firmware behind a TCP socket, e.g. what ser2net would expose."""

    def handle(self):
        sim = SimDevice()
        self.request.sendall(sim.read_ready(10**9))
        while True:
            data = self.request.recv(256)
            if not data:
                return
            sim.write(data, 0)
            self.request.sendall(sim.read_ready(10**12))


def test_socket_url_with_real_timeouts():
    srv = socketserver.TCPServer(("127.0.0.1", 0), _SimTCP)
    t = threading.Thread(target=srv.serve_forever, daemon=True)
    t.start()
    try:
        port = srv.server_address[1]
        ee = EndEffector(f"socket://127.0.0.1:{port}", timeout=1.0)
        assert ee.home() == 1
        st = ee.status()
        assert st.homed and st.hole == 1
        ee.close()
    finally:
        srv.shutdown()
        srv.server_close()
    with socket.socket() as s:  # nothing listens here now
        s.bind(("127.0.0.1", 0))
        free = s.getsockname()[1]
    with pytest.raises(DeviceError, match="cannot open end-effector port"):
        EndEffector(f"socket://127.0.0.1:{free}")


def test_steps_per_hole_agree_with_the_sizing_module():
    sizing = pytest.importorskip("leafkit.sizing", reason="the sizing module is not in this checkout")
    for holes, angle in ((20, 1.8), (10, 1.8), (8, 0.9)):
        assert sizing.stepper_indexing(holes, angle).steps_per_sample == steps_per_hole(holes, angle)

"""GPS fixes from NMEA: parsing, fix quality, and stale or missing fixes recorded as such."""

from __future__ import annotations

import pytest

from leafkit.device.gps import Fix, GpsReader, GpsSim
from leafkit.errors import DeviceError, InvalidParameter

# examples from the u-blox receiver protocol description (positions in Thalwil, CH)
GGA = b"$GPGGA,092725.00,4717.11399,N,00833.91590,E,1,08,1.01,499.6,M,48.0,M,,*5B\r\n"
RMC = b"$GPRMC,083559.00,A,4717.11437,N,00833.91522,E,0.004,77.52,091202,,,A*57\r\n"


def _nmea(body: str) -> bytes:
    """A sentence with its checksum: XOR of the characters between '$' and '*'."""
    x = 0
    for c in body.encode():
        x ^= c
    return f"${body}*{x:02X}\r\n".encode()


NOFIX = _nmea("GNGGA,092726.00,,,,,0,00,99.99,,,,,,")


def _loop(wait_s=0.2) -> GpsReader:
    return GpsReader("loop://", wait_s=wait_s, flush=False)


def test_checksum_helper_matches_the_published_examples():
    assert _nmea("GPGGA,092725.00,4717.11399,N,00833.91590,E,1,08,1.01,499.6,M,48.0,M,,") == GGA


def test_gga_fix_over_a_real_pyserial_port():
    g = _loop()
    g.port.write(RMC + GGA)
    f = g.fix()
    assert f.state == "ok" and f.quality == 1
    assert f.lat == pytest.approx(47 + 17.11399 / 60, abs=1e-9)
    assert f.lon == pytest.approx(8 + 33.91590 / 60, abs=1e-9)
    assert f.alt == pytest.approx(499.6) and f.sats == 8 and f.hdop == pytest.approx(1.01)
    assert f.gps_utc == "2002-12-09T09:27:25.000Z"  # date from RMC, time from GGA, as the log writes times


def test_no_fix_then_stale_then_none():
    g = _loop()
    g.port.write(NOFIX)
    f = g.fix()
    assert f.state == "none" and f.quality == 0 and f.lat is None  # never had a fix
    g.port.write(GGA)
    assert g.fix().state == "ok"
    g.port.write(NOFIX)
    f = g.fix()
    assert f.state == "stale" and f.quality == 0  # the receiver lost the fix: the old one is marked stale
    assert f.lat == pytest.approx(47.2852332, abs=1e-6) and f.age_s >= 0
    f = g.fix()  # nothing heard at all
    assert f.state == "stale" and f.quality is None and f.age_s >= 0.2


def test_corrupted_sentence_is_not_used():
    g = _loop()
    bad = bytearray(GGA)
    bad[20] ^= 0x01  # breaks the NMEA checksum
    g.port.write(bytes(bad))
    f = g.fix()
    assert f.state == "none" and g.bad_sentences == 1


def test_simulated_receiver_outage_is_recorded():
    g = GpsReader("sim://gps?seed=3&outage=0.5&quality=4")
    states = [g.fix() for _ in range(60)]
    ok = [f for f in states if f.state == "ok"]
    stale = [f for f in states if f.state == "stale"]
    assert ok and stale
    assert all(f.quality == 4 and f.lat is not None for f in ok)
    assert all(f.quality == 0 for f in stale)  # the receiver said "no fix" for those samples
    assert all(f.age_s > 0 for f in stale)


def test_silent_receiver_gives_none_or_stale():
    g = GpsReader("sim://gps?seed=1&silent=1.0", wait_s=0.5)
    f = g.fix()
    assert f.state == "none" and f.quality is None


def test_bad_urls_and_options():
    with pytest.raises(InvalidParameter, match="bogus"):
        GpsReader("sim://gps?bogus=1")
    with pytest.raises(InvalidParameter, match="outage"):
        GpsSim(outage=2.0)
    with pytest.raises(DeviceError, match="/dev/nonexistent-gps"):
        GpsReader("/dev/nonexistent-gps")
    with pytest.raises(InvalidParameter, match="wait_s"):
        GpsReader("loop://", wait_s=0)


def test_missing_fix_object():
    f = Fix.missing()
    assert f.state == "none" and f.lat is None and f.quality is None


def test_fix_times_keep_their_own_day_across_utc_midnight():
    g = _loop()
    fix_gga = _nmea("GPGGA,235959.00,4717.11399,N,00833.91590,E,1,08,1.01,499.6,M,48.0,M,,")
    g.port.write(_nmea("GPRMC,235959.00,A,4717.11437,N,00833.91522,E,0.004,77.52,241226,,,A") + fix_gga)
    assert g.fix().gps_utc == "2026-12-24T23:59:59.000Z"
    # after midnight the receiver loses the fix: the stale fix is still of the 24th, not the 25th
    g.port.write(_nmea("GPRMC,000001.00,V,,,,,,,251226,,,N") + _nmea("GNGGA,000001.00,,,,,0,00,99.99,,,,,,"))
    f = g.fix()
    assert f.state == "stale" and f.gps_utc == "2026-12-24T23:59:59.000Z"
    # a GGA of 00:00:00 read before its epoch's RMC (still 23:59:59 of the 24th) is on the 25th
    g2 = _loop()
    g2.port.write(_nmea("GPRMC,235959.00,A,4717.11437,N,00833.91522,E,0.004,77.52,241226,,,A")
                  + _nmea("GPGGA,000000.00,4717.11399,N,00833.91590,E,1,08,1.01,499.6,M,48.0,M,,"))
    assert g2.fix().gps_utc == "2026-12-25T00:00:00.000Z"


def test_a_dropped_receiver_gives_stale_fixes_and_is_opened_again():
    import socket
    import threading
    import warnings

    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))
    srv.listen(2)
    port = srv.getsockname()[1]

    drop = threading.Event()

    def serve():  # a receiver sends an epoch every 50 ms until it is unplugged
        conn, _ = srv.accept()
        try:
            while not drop.wait(0.05):
                conn.sendall(RMC + GGA)
        except OSError:  # the reader closed first
            pass
        conn.close()

    t = threading.Thread(target=serve)
    t.start()
    g = GpsReader(f"socket://127.0.0.1:{port}", wait_s=0.5, flush=False)
    try:
        assert g.fix().state == "ok"
        drop.set()  # the receiver is unplugged
        t.join()
        with pytest.warns(UserWarning, match="GPS port .* failed"):
            states = [g.fix() for _ in range(3)]  # the receiver is gone: the last fix, marked stale
        assert [f.state for f in states] == ["stale"] * 3 and g.port_failures >= 1
        assert all(f.lat == pytest.approx(47.2852332, abs=1e-6) for f in states)
        drop.clear()
        t = threading.Thread(target=serve)  # it comes back
        t.start()
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # one warning per outage
            for _ in range(5):
                f = g.fix()
                if f.state == "ok":
                    break
        assert f.state == "ok"
    finally:
        drop.set()
        g.close()
        t.join(timeout=5)
        srv.close()

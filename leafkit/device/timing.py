"""Timelines of a simulated end effector: what the coil and the stepper did, and when.

:func:`segments` turns the trace of a :class:`~leafkit.device.firmware_sim.SimDevice`
(opened with ``sim://?trace=1``) into bars for a timing chart; :func:`coil_violations`
checks every solenoid pulse against the pulse-length limit and the duty-cycle guard.
"""

from __future__ import annotations


def segments(trace: list[tuple], step_ms: int = 5) -> list[dict]:
    """Bars ``{"kind", "start_ms", "end_ms", "hole"}`` from a device trace (device milliseconds).

    kinds: ``punch`` (coil on), ``move`` (consecutive steps), ``boot`` (a reset), ``reply`` (zero length).
    """
    out: list[dict] = []
    move = None
    for t, kind, arg in trace:
        if kind == "step":
            if move is not None and t - move["end_ms"] <= 2 * step_ms:
                move["end_ms"] = t + step_ms
                move["steps"] += 1
            else:
                move = {"kind": "move", "start_ms": t, "end_ms": t + step_ms, "hole": None, "steps": 1}
                out.append(move)
            continue
        move = None
        if kind == "coil_on":
            out.append({"kind": "punch", "start_ms": t, "end_ms": t, "hole": int(arg)})
        elif kind == "coil_off":
            for seg in reversed(out):
                if seg["kind"] == "punch":
                    seg["end_ms"] = t
                    break
        elif kind == "boot":
            out.append({"kind": "boot", "start_ms": t, "end_ms": t, "hole": None})
        elif kind == "reply":
            out.append({"kind": "reply", "start_ms": t, "end_ms": t, "hole": None, "text": arg})
    return out


def coil_violations(pulses: list[tuple[int, int]], max_pulse_ms: int, duty_pct: int) -> list[str]:
    """Pulses (on_ms, off_ms) longer than ``max_pulse_ms`` or with too short a rest before them.

    The guard: after a pulse of length L the coil rests at least L * (100 - duty) / duty.
    """
    bad = []
    for i, (on, off) in enumerate(pulses):
        if off - on > max_pulse_ms:
            bad.append(f"pulse {i} lasted {off - on} ms > {max_pulse_ms} ms")
        if i:
            p_on, p_off = pulses[i - 1]
            need = (p_off - p_on) * (100 - duty_pct) // duty_pct
            if on - p_off < need:
                bad.append(f"pulse {i} came {on - p_off} ms after the previous one, needed {need} ms")
    return bad

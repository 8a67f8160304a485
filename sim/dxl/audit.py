"""Did a client take a stale reply as data? Compare what it accepted with what the device answered.

The device (`DxlDevice.reply_log`, a list) records, for every status packet it sends, the index of
the packet it answers, the bytes and the injected extra delay. The client records, for every reply
it accepted, the index of the request it sent (among its own packets) plus the error byte and
params it took. With `offset` = the device's packet count when the client started (the client is
the only talker on the bus), the reply to client request k is the device's reply to packet
k + offset. An acceptance is stale when that request got no reply, when its reply was injected late
by more than the client's timeout (it cannot have arrived in time, so what was accepted was another
reply), or when the accepted content differs from it. PING replies (3 params: model number and
firmware, constants) are judged by content only: any PING reply answers a PING truly.
"""

from __future__ import annotations

from sim.dxl import packet as P


def audit_replies(accepted: list[tuple[int, int, bytes]], reply_log: list[tuple[int, bytes, float]],
                  offset: int, timeout_s: float) -> dict[str, int]:
    """Counts: "accepted" replies, of which "stale"; "late sent" = replies the device sent late by
    more than `timeout_s` (stale replies offered to the client)."""
    replies = {index: (raw, delay) for index, raw, delay in reply_log}
    stale = 0
    for k, error, params in accepted:
        got = replies.get(k + offset)
        if got is None:
            stale += 1
            continue
        raw, delay = got
        status = P.decode(raw)
        same = status.crc_ok and (status.params[0], status.params[1:]) == (error, params)
        if not same or (delay > timeout_s and len(params) != 3):
            stale += 1
    late = sum(1 for _, _, delay in reply_log if delay > timeout_s)
    return {"accepted": len(accepted), "stale": stale, "late sent": late}

"""``--control``: only the supervisor pauses and releases the simulation."""

from __future__ import annotations

import pytest

from kernel.dialect import mavlink
from sil.wire.link import Link

from .test_flight import Flight, _command


@pytest.mark.sil
def test_only_the_control_address_pauses_or_continues():
    with Link("control", system_id=255, component_id=190) as ctl, \
            Link("stranger", system_id=255, component_id=190) as stranger:
        with Flight(paused=True, control=ctl.address) as f:
            assert _command(stranger, f.server.address, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0) is None
            assert f.server.paused  # a stranger's continue is dropped, unanswered
            ack = _command(ctl, f.server.address, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 1.0)
            assert ack.result == mavlink.MAV_RESULT_ACCEPTED and not f.server.paused
            assert _command(stranger, f.server.address, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0.0) is None
            assert not f.server.paused  # nor may it freeze a running simulation
            c = f.server.counters
            assert c.commands_foreign == 2 and c.commands_accepted == 1

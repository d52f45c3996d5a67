"""Pushing parameters: the pure logic, and the client against a real parameter
server over loopback UDP, directly and through a seeded lossy relay."""

import math
import random
import select
import socket
import threading

import pytest

from autopilot.param_service import ParamServer
from autopilot.params import ParamSpec, ParamStore
from kernel.dialect import mavlink
from kernel.params import ParamType, float32
from qpsil.paramclient import (
    ClientConfig,
    ParamClient,
    ParamReading,
    PushError,
    PushTimeout,
    encoding_for,
    values_equal,
)
from qpsil.push import Outcome, Status, check_requested, plan_changes, push
from sil.wire.params import Encoding, param_id_text

TABLE = (
    ParamSpec("Q_RLL_P", ParamType.REAL32, 1.5, 0.0, 10.0),
    ParamSpec("Q_RLL_I", ParamType.REAL32, 0.3, 0.0, 10.0),
    ParamSpec("Q_RLL_D", ParamType.REAL32, 0.05, 0.0, 2.0),
    ParamSpec("Q_RLL_DAMP", ParamType.REAL32, 0.12, 0.0, 2.0),
    ParamSpec("Q_PIT_P", ParamType.REAL32, 1.5, 0.0, 10.0),
    ParamSpec("Q_PIT_I", ParamType.REAL32, 0.3, 0.0, 10.0),
    ParamSpec("Q_PIT_D", ParamType.REAL32, 0.05, 0.0, 2.0),
    ParamSpec("F_RLL_P", ParamType.REAL32, 1.0, 0.0, 10.0),
    ParamSpec("SYSID_THISMAV", ParamType.INT32, 1, 1, 255),
    ParamSpec("BIG_COUNT", ParamType.INT32, 0, -(2**31), 2**31 - 1),
    ParamSpec("FS_ACTION", ParamType.UINT8, 1, 0, 3),
)
NEW_GAINS = {"Q_RLL_P": 1.8, "Q_RLL_I": 0.25, "Q_RLL_D": 0.07, "Q_PIT_P": 1.65,
             "Q_PIT_I": 0.3, "Q_PIT_D": 0.06}
FAST = ClientConfig(timeout_s=0.2, retries=4, heartbeat_timeout_s=3.0)


def quiet(_line):
    pass


def make_server(**kw) -> ParamServer:
    kw.setdefault("heartbeat_hz", 20.0)
    return ParamServer(ParamStore(TABLE, warn=quiet), **kw)


def endpoint(addr) -> str:
    return f"udp:{addr[0]}:{addr[1]}"


def defaults() -> dict:
    return {s.name: s.default for s in TABLE}


class LossyRelay:
    """Forwards datagrams between one client and a server, dropping each with
    probability ``loss`` in both directions, decided by seeded generators."""

    def __init__(self, server, loss: float, seed: int):
        self.server = server
        self.loss = loss
        self.up = random.Random(seed * 2 + 1)  # client -> server
        self.down = random.Random(seed * 2 + 2)  # server -> client
        self.front = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.front.bind(("127.0.0.1", 0))
        self.back = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.back.bind(("127.0.0.1", 0))
        self.client = None
        self.dropped = [0, 0]
        self.passed = [0, 0]
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    @property
    def address(self):
        return self.front.getsockname()

    def _run(self):
        while not self._stop.is_set():
            ready, _, _ = select.select([self.front, self.back], [], [], 0.02)
            for sock in ready:
                data, addr = sock.recvfrom(65536)
                if sock is self.front:
                    self.client = addr
                    if self.up.random() < self.loss:
                        self.dropped[0] += 1
                        continue
                    self.passed[0] += 1
                    self.back.sendto(data, self.server)
                elif self.client is not None:
                    if self.down.random() < self.loss:
                        self.dropped[1] += 1
                        continue
                    self.passed[1] += 1
                    self.front.sendto(data, self.client)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=5)
        self.front.close()
        self.back.close()


# -- pure logic ------------------------------------------------------------------
def test_encoding_choice():
    bw, cc = mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert encoding_for(mavlink.MAV_AUTOPILOT_PX4, None)[0] is Encoding.BYTEWISE
    assert encoding_for(mavlink.MAV_AUTOPILOT_PX4, cc)[0] is Encoding.BYTEWISE  # by the heartbeat
    assert encoding_for(mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA, bw)[0] is Encoding.C_CAST
    assert encoding_for(mavlink.MAV_AUTOPILOT_GENERIC, bw)[0] is Encoding.BYTEWISE
    assert encoding_for(mavlink.MAV_AUTOPILOT_GENERIC, cc)[0] is Encoding.C_CAST
    enc, why = encoding_for(mavlink.MAV_AUTOPILOT_GENERIC, None)
    assert enc is Encoding.C_CAST and "assumed" in why
    assert "assumed" in encoding_for(mavlink.MAV_AUTOPILOT_GENERIC, 0)[1]


def test_values_equal_within_float32_precision():
    assert values_equal(0.1, float32(0.1), ParamType.REAL32)
    assert values_equal(1.8, 1.8000001, ParamType.REAL32)
    assert not values_equal(1.8, 1.8001, ParamType.REAL32)
    assert not values_equal(math.nan, math.nan, ParamType.REAL32)
    assert values_equal(0.0, -0.0, ParamType.REAL32)
    assert values_equal(5, 5.0, ParamType.INT32) and not values_equal(5, 5.5, ParamType.INT32)


def test_plan_types_values_as_the_target_does():
    current = {"A": ParamReading("A", 1, ParamType.INT32, 0, 2), "B": ParamReading("B", 0.5, ParamType.REAL32, 1, 2)}
    plan = plan_changes(current, {"A": 3.0, "B": 0.5}, {"A": "x"})
    assert [(c.name, c.requested, c.status, c.source) for c in plan] == [
        ("A", 3, Status.NOT_WRITTEN, "x"), ("B", 0.5, Status.UNCHANGED, "")]
    with pytest.raises(PushError, match="A: 2.5 is not an integer, the target types it INT32"):
        plan_changes(current, {"A": 2.5})


@pytest.mark.parametrize("bad, match", [({"X": math.nan}, "not finite"), ({"X": "1"}, "must be a number"),
                                        ({"A" * 17: 1.0}, "17 characters"), ({}, "nothing to push")])
def test_bad_requests_are_refused(bad, match):
    with pytest.raises(PushError, match=match):
        check_requested(bad)


def test_bad_config_is_refused():
    with pytest.raises(PushError, match="retries"):
        ClientConfig(retries=0)
    with pytest.raises(PushError, match="timeout_s"):
        ClientConfig(timeout_s=math.nan)
    with pytest.raises(PushError, match="heartbeat_period_s"):
        ClientConfig(heartbeat_period_s=0.0)
    assert ClientConfig(heartbeat_period_s=None).heartbeat_period_s is None  # announce only


# -- against a real server --------------------------------------------------------
@pytest.fixture
def server():
    with make_server() as srv:
        yield srv


def connect(addr, **kw) -> ParamClient:
    return ParamClient.connect(to=endpoint(addr), config=kw.pop("config", FAST), **kw)


def test_push_sets_and_verifies(server):
    with connect(server.address) as client:
        assert client.target.system_id == 1 and client.target.encoding is Encoding.C_CAST
        result = push(client, NEW_GAINS, sources={"Q_RLL_P": "quad/roll kp"})
    assert result.outcome is Outcome.APPLIED and result.ok
    by = {c.name: c for c in result.changes}
    assert by["Q_PIT_I"].status is Status.UNCHANGED and client.sent_sets == 5
    assert by["Q_RLL_P"].status is Status.SET and by["Q_RLL_P"].old == 1.5
    assert by["Q_RLL_P"].source == "quad/roll kp"
    for name, v in NEW_GAINS.items():
        assert server.store[name] == float32(v) == by[name].final


def test_dry_run_writes_nothing(server):
    with connect(server.address) as client:
        result = push(client, NEW_GAINS, dry_run=True)
    assert result.outcome is Outcome.DRY_RUN
    assert {c.status for c in result.changes} == {Status.WOULD_SET, Status.UNCHANGED}
    assert server.service.stats.sets_accepted + server.service.stats.sets_rejected == 0
    assert server.store.values() == defaults()


def test_nothing_to_do(server):
    with connect(server.address) as client:
        result = push(client, {"Q_RLL_P": 1.5})
    assert result.outcome is Outcome.NOTHING_TO_DO and client.sent_sets == 0


def test_unknown_name_aborts_before_any_write(server):
    with connect(server.address) as client:
        with pytest.raises(PushError, match="not on the target .*: Q_RLL_X .*nothing written"):
            push(client, {"Q_RLL_P": 2.0, "Q_RLL_X": 1.0})
        assert client.sent_sets == 0
    assert server.service.stats.sets_accepted + server.service.stats.sets_rejected == 0
    assert server.store.values() == defaults()


def test_rejected_value_rolls_back_everything(server):
    request = dict(NEW_GAINS, Q_PIT_D=5.0, F_RLL_P=2.0)  # Q_PIT_D above max 2
    with connect(server.address) as client:
        result = push(client, request)
    assert result.outcome is Outcome.ROLLED_BACK and not result.ok and result.target_unchanged
    by = {c.name: c for c in result.changes}
    assert by["Q_PIT_D"].status is Status.REJECTED and "above max 2" in by["Q_PIT_D"].reason
    assert by["Q_RLL_P"].status is Status.ROLLED_BACK and by["Q_RLL_P"].final == 1.5
    assert by["F_RLL_P"].status is Status.NOT_WRITTEN
    assert "rolled back" in result.message and "target unchanged" in result.message
    assert server.store.values() == defaults()


def test_target_that_stores_another_value_is_rolled_back(server):
    store = server.store
    real_set = store.set
    store.set = lambda name, v: real_set(name, min(v, 1.6) if name == "Q_PIT_P" else v)  # clamps
    with connect(server.address) as client:
        result = push(client, NEW_GAINS)
    by = {c.name: c for c in result.changes}
    assert result.outcome is Outcome.ROLLED_BACK
    assert by["Q_PIT_P"].status is Status.REJECTED and by["Q_PIT_P"].final == 1.5
    assert "old value restored" in by["Q_PIT_P"].reason
    assert store.values() == defaults()


def test_silent_target_makes_a_failed_rollback_visible(server):
    handle = server.service.handle

    def applies_but_never_echoes(msg, addr):
        if msg.get_type() == "PARAM_SET" and param_id_text(msg.param_id) == "Q_RLL_I":
            server.store.set("Q_RLL_I", msg.param_value)
            return True
        return handle(msg, addr)

    server.service.handle = applies_but_never_echoes
    config = ClientConfig(timeout_s=0.05, retries=2, heartbeat_timeout_s=3.0)
    with connect(server.address, config=config) as client:
        result = push(client, {"Q_RLL_P": 2.0, "Q_RLL_I": 0.5})
    by = {c.name: c for c in result.changes}
    assert result.outcome is Outcome.ROLLBACK_FAILED and not result.ok and not result.target_unchanged
    assert by["Q_RLL_I"].status is Status.ROLLBACK_FAILED and by["Q_RLL_I"].final is None
    assert by["Q_RLL_P"].status is Status.ROLLED_BACK and server.store["Q_RLL_P"] == 1.5
    assert "ROLLBACK FAILED for Q_RLL_I" in result.message


def test_unreachable_target_is_a_clear_timeout():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]  # bound, silent
    try:
        with pytest.raises(PushTimeout, match=f"no autopilot HEARTBEAT from udp:127.0.0.1:{port} within 0.3 s"):
            ParamClient.connect(to=f"udp:127.0.0.1:{port}", config=ClientConfig(heartbeat_timeout_s=0.3))
    finally:
        probe.close()
    with pytest.raises(PushError, match=r"expected HOST:PORT in .nonsense. \(accepted: udpin:HOST:PORT"):
        ParamClient.connect(to="nonsense")
    with pytest.raises(PushError, match="exactly one"):
        ParamClient.connect()


def test_listen_mode_answers_the_autopilots_source():
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    with make_server(targets=[("127.0.0.1", port)]) as srv:
        with ParamClient.connect(listen=f"udp:127.0.0.1:{port}", config=FAST) as client:
            assert client.target.address == srv.address
            result = push(client, {"Q_RLL_P": 2.0})
    assert result.outcome is Outcome.APPLIED and srv.store["Q_RLL_P"] == 2.0


def test_heartbeats_of_ground_stations_are_not_autopilots():
    gcs = make_server(autopilot=mavlink.MAV_AUTOPILOT_INVALID, vehicle_type=mavlink.MAV_TYPE_GCS)
    with gcs:
        with pytest.raises(PushTimeout):
            connect(gcs.address, config=ClientConfig(heartbeat_timeout_s=0.4))


@pytest.mark.parametrize(
    "server_kw, expected",
    [
        (dict(autopilot=mavlink.MAV_AUTOPILOT_PX4), Encoding.BYTEWISE),
        (dict(autopilot=mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA), Encoding.C_CAST),
        (dict(autopilot=mavlink.MAV_AUTOPILOT_GENERIC, encoding=Encoding.BYTEWISE), Encoding.BYTEWISE),
        (dict(autopilot=mavlink.MAV_AUTOPILOT_GENERIC, answer_version=False), Encoding.C_CAST),
    ],
    ids=["px4-heartbeat", "ardupilot-heartbeat", "generic-autopilot-version", "generic-silent"],
)
def test_integer_encoding_round_trips(server_kw, expected):
    with make_server(**server_kw) as srv:
        with connect(srv.address) as client:
            assert client.target.encoding is expected
            request = {"SYSID_THISMAV": 200, "FS_ACTION": 3, "Q_RLL_P": 2.5}
            if expected is Encoding.BYTEWISE:
                request["BIG_COUNT"] = -123456789  # exact only byte-wise
            result = push(client, request)
            assert result.outcome is Outcome.APPLIED, result.message
            got, missing = client.read(request)
        assert not missing
        for name, value in request.items():
            assert srv.store[name] == value and got[name].value == value
        assert got["SYSID_THISMAV"].type is ParamType.INT32 and got["FS_ACTION"].type is ParamType.UINT8


def test_c_cast_refuses_integers_it_cannot_carry(server):
    with connect(server.address) as client:
        with pytest.raises(PushError, match="not exact as a C-cast"):
            push(client, {"BIG_COUNT": 2**24 + 1})
        assert client.sent_sets == 0
    assert server.store.values() == defaults()


def test_list_all_reads_every_parameter(server):
    with connect(server.address) as client:
        got, count, missing = client.list_all()
    assert count == len(TABLE) and not missing
    assert [got[i].name for i in range(count)] == [s.name for s in TABLE]


# -- 20 % loss both ways -----------------------------------------------------------
LOSSY = ClientConfig(timeout_s=0.05, retries=12, heartbeat_timeout_s=5.0)


def _lossy_push(seed: int, request: dict):
    with make_server() as srv, LossyRelay(srv.address, 0.2, seed) as relay:
        try:
            with connect(relay.address, config=LOSSY) as client:
                result = push(client, request)
        except PushError as exc:  # aborted before any write (reads lost): nothing changed
            assert srv.service.stats.sets_accepted == 0, exc
            assert srv.store.values() == defaults()
            return None, relay
        final = srv.store.values()
    for c in result.changes:  # what the result claims is what the server holds
        if c.final is not None:
            assert values_equal(final[c.name], c.final, c.type), (seed, c)
    return (result, final), relay


# A push may abort before writing anything (its reads lost 13 times): allowed
# for a seed, but most must get through, or these tests would pass on
# nothing (measured: every seed does).


def test_push_under_20_percent_loss_is_verified_or_rolled_back():
    done = 0
    for seed in range(12):
        out, relay = _lossy_push(seed, NEW_GAINS)
        assert sum(relay.dropped) > 0, seed  # the relay really dropped packets
        if out is None:
            continue
        done += 1
        result, final = out
        assert result.outcome in (Outcome.APPLIED, Outcome.ROLLED_BACK), (seed, result.message)
        if result.outcome is Outcome.APPLIED:
            assert all(values_equal(final[n], v, ParamType.REAL32) for n, v in NEW_GAINS.items()), seed
        else:
            assert final == defaults(), (seed, result.message)
    assert done >= 6, f"only {done} of 12 lossy pushes got through"


def test_rejection_under_20_percent_loss_rolls_back():
    done = 0
    for seed in range(6):
        out, _ = _lossy_push(seed, dict(NEW_GAINS, SYSID_THISMAV=999))  # above max 255
        if out is None:
            continue
        done += 1
        result, final = out
        assert result.outcome is Outcome.ROLLED_BACK, (seed, result.message)
        assert final == defaults(), seed
    assert done >= 3, f"only {done} of 6 lossy rejected pushes got through"


@pytest.mark.parametrize("seed", range(3))
def test_list_under_20_percent_loss_fills_the_gaps(seed):
    with make_server() as srv, LossyRelay(srv.address, 0.2, 100 + seed) as relay:
        with connect(relay.address, config=LOSSY) as client:
            got, count, missing = client.list_all()
    assert count == len(TABLE) and not missing
    assert [got[i].name for i in range(count)] == [s.name for s in TABLE]

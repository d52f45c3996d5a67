"""The autopilot as a real ground station sees it: MAVProxy (PyPI ``mavproxy``)
connected to a real-time SIL (flight + autopilot processes), driven over its
stdin as a person would type: mode names, arm, takeoff, a parameter write,
position and home, and no refused-command spam.

MAVProxy takes qpsil's mode names from pymavlink's custom mode map, which
``autopilot.modenames.install`` writes under ``$HOME`` (a temporary one
here: MAVProxy writes there too)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from autopilot.config import PARAMS
from autopilot.modenames import install, mode_names
from tests.autopilot.silrig import SilRig

MAVPROXY = shutil.which("mavproxy.py") or str(Path(sys.executable).parent / "mavproxy.py")

pytestmark = [pytest.mark.sil,
              pytest.mark.skipif(not Path(MAVPROXY).exists(), reason="mavproxy (pip install mavproxy) not installed")]


class MavProxy:
    """A MAVProxy process on stdin/stdout, its output collected line by line."""

    def __init__(self, port: int, tmp: Path) -> None:
        home = tmp / "home"
        home.mkdir()
        install(home / ".pymavlink" / "custom_mode_map.json")
        env = dict(os.environ, HOME=str(home), MAVLINK20="1")
        self.proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpout:127.0.0.1:{port}", "--source-system=255",
             f"--state-basedir={tmp / 'state'}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env, text=True,
            cwd=tmp)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    @property
    def text(self) -> str:
        return "\n".join(self.lines)

    def wait_for(self, needle: str, timeout: float = 60.0, since: int = 0) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if any(needle in line for line in self.lines[since:]):
                return True
            if self.proc.poll() is not None:
                return False
            time.sleep(0.1)
        return False

    def type(self, command: str, expect: str, timeout: float = 30.0) -> None:
        """Type ``command`` and wait for ``expect`` in the output that follows."""
        since = len(self.lines)
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()
        assert self.wait_for(expect, timeout, since), \
            f"{command!r}: no {expect!r} in MAVProxy's output:\n" + "\n".join(self.lines[since:])

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._reader.join(5)


def test_mavproxy_flies_the_quadplane_by_mode_names(tmp_path):
    with SilRig(tmp_path / "rig", realtime_speed=1.0) as rig:
        rig.release()
        mp = MavProxy(rig.ap_addr[1], tmp_path)
        try:
            # connected, the mode shown by name, the whole parameter list read
            assert mp.wait_for("Mode DISARMED", 60), mp.text
            assert mp.wait_for(f"Received {len(PARAMS)} parameters", 90), mp.text
            mp.type("mode", "Available modes")
            assert all(name in mp.lines[-1] for name in mode_names().values()), mp.lines[-1]
            mp.type("arm throttle", "Mode HOVER")
            mp.type("takeoff 10", "Mode TAKEOFF")
            assert mp.wait_for("takeoff complete", 60), mp.text
            mp.type("param set Q_RLL_P 1.6", "HOVER>")
            mp.type("param show Q_RLL_P", "1.60000")
            mp.type("mode LAND", "Mode LAND")  # by name: DO_SET_MODE with custom mode 6
            mp.type("mode hover", "Mode HOVER")  # lower case, as MAVProxy upper-cases it
            mp.type("status HOME_POSITION", "latitude : 18587000")
            mp.type("status GLOBAL_POSITION_INT", "relative_alt")
            mp.type("status EXTENDED_SYS_STATE", "vtol_state : 3, landed_state : 2")  # MC, in the air
            mp.type("status SYS_STATUS", "battery_remaining")
        finally:
            mp.close()
            code, stats = rig.stop()
        out = mp.text
        saved = json.loads(rig.params_path.read_text())["params"]
        assert abs(saved["Q_RLL_P"] - 1.6) < 1e-6  # the write reached the autopilot and its file
        # every command acknowledged, none refused, no refusal text (MAVProxy
        # asks for HOME_POSITION every 2 s until it has one)
        acks = [line for line in out.splitlines() if "Got COMMAND_ACK" in line]
        assert acks and all(line.endswith("ACCEPTED") for line in acks), acks
        assert "refused" not in out and "GET_HOME_POSITION" not in out and "fence breach" not in out, out
        assert stats["counters"]["commands_refused"] == 0, stats["counters"]
        assert " refused: " not in rig.log_text()
        assert code == 0

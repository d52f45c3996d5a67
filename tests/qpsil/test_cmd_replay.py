"""``qpsil replay`` on a recorded session, to a loopback "ground station"."""

from __future__ import annotations

import pytest

from qpsil.cli import main as qpsil
from tests.sil.fake_session import record_session
from tests.sil.test_replay import Station


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = tmp_path_factory.mktemp("replay") / "session.mcap"
    return path, record_session(path, session=None)


def test_cli_replay(recorded, capsys):
    path, _ = recorded
    st = Station()
    try:
        rc = qpsil(["replay", str(path), "--speed", "0", "--to",
                    f"udp:127.0.0.1:{st.address[1]}", "--quiet", "--link", "gcs"])
        frames = st.frames()
    finally:
        st.close()
    assert rc == 0 and frames
    assert "sent" in capsys.readouterr().err
    assert qpsil(["replay", str(path.with_name("missing.mcap"))]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no such file" in err

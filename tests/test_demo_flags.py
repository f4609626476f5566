"""wvc-demo refuses a bad flag as wvc-sim does: one line on stderr naming the flag and what is allowed, exit
status 2, and nothing started (no server banner on stdout, no file or folder made). Each case runs the installed
demo in a subprocess, with ``--headless --duration`` so that a flag let through ends the run instead of serving."""

from __future__ import annotations

import ctypes
import errno
import os
import socket
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}
ENV.pop("PYTHONPATH", None)
RUN = ("--headless", "--duration", "0.5")
PR_CAPBSET_DROP, CAP_NET_BIND_SERVICE = 24, 10


def run_demo(*args: str, cwd, preexec_fn=None) -> subprocess.CompletedProcess:
    """wvc-demo with ``args``, to its end."""
    return subprocess.run(
        [sys.executable, "-m", "wvc_demo.main", *args],
        env=ENV,
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,  # a hang guard: a refusal takes the import time (~1-2 s), a headless run its --duration more
        preexec_fn=preexec_fn,
    )


def refused(*args: str, cwd, preexec_fn=None) -> str:
    """Run wvc-demo with ``args``; check it refused them in one line and started nothing; return that line."""
    proc = run_demo(*args, cwd=cwd, preexec_fn=preexec_fn)
    lines = proc.stderr.splitlines()
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    assert len(lines) == 1, proc.stderr[-2000:]
    assert proc.stdout == "", f"something started before the refusal: {proc.stdout[-500:]}"
    assert lines[0].startswith("wvc-demo: error: ")
    return lines[0]


@pytest.mark.parametrize(
    ("args", "flag", "allowed"),
    [
        (("--port", "99999"), "--port=99999", "[0, 65535]"),
        (("--port", "-1"), "--port=-1", "[0, 65535]"),
        (("--port", "http"), "--port=http", "[0, 65535]"),
        (("--rate", "0"), "--rate=0", "[0.05, 20]"),
        (("--rate", "-1"), "--rate=-1", "[0.05, 20]"),
        (("--rate", "100"), "--rate=100", "[0.05, 20]"),
        (("--rate", "nan"), "--rate=nan", "[0.05, 20]"),
        (("--duration", "-5"), "--duration=-5", "> 0"),
        (("--duration", "nan"), "--duration=nan", "> 0"),
        (("--max-clients", "0"), "--max-clients=0", "[1, 1000]"),
        (("--next-after", "0"), "--next-after=0", "(0, 3600]"),
        (("--software-render-scale", "0"), "--software-render-scale=0", "[0.25, 1]"),
        (("--ghosts", "wvt,foo"), "--ghosts=wvt,foo", "'foo' is not a structure; allowed a comma-separated list"),
        (("--device-port", "70000"), "--device-port=70000", "[0, 65535]"),
        (("--device-port", "udp"), "--device-port=udp", "[0, 65535]"),
        (("--max-sessions", "0"), "--max-sessions=0", "[1, 1000]"),
        (("--max-sessions", "1001"), "--max-sessions=1001", "[1, 1000]"),
        (("--max-per-address", "0"), "--max-per-address=0", "[1, 1000]"),
        (("--session-grace", "-1"), "--session-grace=-1", "[0, 3600] s"),
    ],
)
def test_a_value_out_of_range_is_refused_naming_the_flag_and_its_range(args, flag, allowed, tmp_path):
    # --duration after the case's own: argparse keeps the last, so the case's --duration is the one checked
    run = RUN if args[0] != "--duration" else RUN[:1]
    line = refused("--port", "0", *run, *args, cwd=tmp_path)
    assert line.startswith(f"wvc-demo: error: {flag} refused: ") and allowed in line, line


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (("--device-port", "0"), "a master device drives one session"),
        (("--lesson", "a_delay_and_wave_variables"), "the teacher pushes a lesson step to every session"),
        (("--headless", "--duration", "1"), "a lab is its students' pages"),
    ],
)
def test_a_flag_of_the_shared_session_is_refused_with_lab_saying_why(args, why, tmp_path):
    line = refused("--port", "0", "--lab", *args, cwd=tmp_path)
    assert line.startswith(f"wvc-demo: error: {args[0]} refused with --lab: {why}"), line


def test_a_record_path_in_a_missing_folder_is_refused_and_no_folder_is_made(tmp_path):
    missing = tmp_path / "no" / "such"
    line = refused("--port", "0", *RUN, "--record", str(missing / "x.rrd"), cwd=tmp_path)
    assert line.startswith("wvc-demo: error: --record ") and "does not exist" in line and "allowed" in line
    assert not (tmp_path / "no").exists()


def test_a_stats_file_in_a_missing_folder_is_refused_before_the_run(tmp_path):
    line = refused("--port", "0", *RUN, "--stats-json", str(tmp_path / "no" / "s.json"), cwd=tmp_path)
    assert line.startswith("wvc-demo: error: --stats-json ") and "does not exist" in line


def test_a_traces_dir_that_is_not_a_folder_is_refused(tmp_path):
    line = refused("--port", "0", *RUN, "--traces-dir", str(tmp_path / "none"), cwd=tmp_path)
    assert line.startswith("wvc-demo: error: --traces-dir ") and "allowed an existing folder" in line


def test_a_busy_port_is_reported_as_busy(tmp_path):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        line = refused("--port", str(port), *RUN, cwd=tmp_path)
    assert line.startswith(f"wvc-demo: error: --port={port} refused: ") and "is busy" in line, line


def test_a_busy_device_port_is_reported_as_busy(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        line = refused("--port", "0", *RUN, "--device-port", str(port), cwd=tmp_path)
    assert line.startswith(f"wvc-demo: error: --device-port={port} refused: UDP port {port}") and "busy" in line, line


def test_an_address_not_of_this_machine_is_reported_as_such_not_as_busy(tmp_path):
    """192.0.2.1 is TEST-NET-1 (RFC 5737), no machine's address: binding it fails with EADDRNOTAVAIL (a bind
    only; nothing is sent)."""
    with socket.socket() as s:
        try:
            s.bind(("192.0.2.1", 0))
        except OSError as e:
            assert e.errno == errno.EADDRNOTAVAIL
        else:
            pytest.skip("192.0.2.1 is an address of this machine")
    line = refused("--host", "192.0.2.1", "--port", "8080", *RUN, cwd=tmp_path)
    assert line.startswith("wvc-demo: error: --host=192.0.2.1 refused: not an address of this machine"), line
    assert "busy" not in line


def _drop_bind_privilege() -> None:
    """In the child, before exec: drop CAP_NET_BIND_SERVICE from the bounding set, so that even root's exec'd
    process may not bind a port below 1024 (as a user without the privilege may not)."""
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_CAPBSET_DROP, CAP_NET_BIND_SERVICE, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP) failed")


def _privileged_port() -> int:
    """A port below 1024 that a process without the privilege may not bind (skips if there is none)."""
    with open("/proc/sys/net/ipv4/ip_unprivileged_port_start") as f:
        start = int(f.read())
    if start <= 1:
        pytest.skip("every port may be bound without privilege here (ip_unprivileged_port_start)")
    return start - 1


def test_a_privileged_port_is_reported_as_permission_denied_not_as_busy(tmp_path):
    port = _privileged_port()
    preexec = None
    if os.geteuid() == 0:
        try:  # can this machine drop the privilege? (a container may not allow it)
            subprocess.run([sys.executable, "-c", "pass"], preexec_fn=_drop_bind_privilege, check=True, timeout=60)
        except (subprocess.SubprocessError, OSError):
            pytest.skip("cannot drop CAP_NET_BIND_SERVICE for the child")
        preexec = _drop_bind_privilege
    line = refused("--port", str(port), *RUN, cwd=tmp_path, preexec_fn=preexec)
    assert line.startswith(f"wvc-demo: error: --port={port} refused: permission denied"), line
    assert "ports below 1024 need privileges" in line and "busy" not in line


def test_preset_and_set_speak_as_wvc_sim(tmp_path):
    """``--preset`` as ``wvc-sim --preset``, a refused one in one line; ``--set a=1 b=2`` as wvc-sim's grammar."""
    line = refused("--port", "0", *RUN, "--preset", "no_such_preset", cwd=tmp_path)
    assert "unknown preset 'no_such_preset'" in line and "paper_fig14_wvc" in line, line
    bad = tmp_path / "bad.toml"
    bad.write_text("[params]\nk_p = -1\n")
    line = refused("--port", "0", *RUN, "--preset", str(bad), cwd=tmp_path)
    assert "k_p=-1.0 refused" in line, line
    rec = tmp_path / "s.rrd"
    args = ["--port", "0", *RUN, "--preset", "paper_fig12_direct", "--set", "k_p=0.7", "force_limit=50"]
    proc = run_demo(*args, "--set", "k_f=1.5", "--record", str(rec), cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    from wvc_sim.presets import load_preset
    from wvc_sim.recording import read_recording

    p = read_recording(rec).initial_params  # what the session ran with
    assert load_preset("paper_fig12_direct")["structure"] == p.structure == "direct"
    assert (p.k_p, p.k_f, p.force_limit) == (0.7, 1.5, 50.0)

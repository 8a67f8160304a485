"""`gonio sim-dxl`: prints the pty path first, serves the SDK, exits 0 on SIGTERM and SIGINT."""

import signal
import subprocess
import sys

import pytest
from dynamixel_sdk import COMM_SUCCESS, PacketHandler, PortHandler

# A real-time round trip with a subprocess emulator on a pty: on 2 loaded cores a reply can miss
# the SDK's timeout, so these tests (and only these) may rerun, shown in the summary (-raR).
PTY_RETRY = pytest.mark.flaky(reruns=2, reruns_delay=0.2)


@pytest.mark.parametrize("sig,model,number", [(signal.SIGTERM, "xl430-w250", 1060),
                                              (signal.SIGINT, "xm430-w350", 1020)])
@PTY_RETRY
def test_sim_dxl_command_serves_until_signalled(sig, model, number):
    proc = subprocess.Popen([sys.executable, "-m", "gonio", "sim-dxl", "--model", model, "--id", "3"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        assert path.startswith("/dev/"), (path, proc.stderr.read() if proc.poll() is not None else "")
        port = PortHandler(path)
        assert port.openPort() and port.setBaudRate(57600)
        for _ in range(5):  # the server may be descheduled on a loaded machine: retry a timeout
            model_number, comm, err = PacketHandler(2.0).ping(port, 3)
            if comm == COMM_SUCCESS:
                break
        port.closePort()
        assert (model_number, comm, err) == (number, COMM_SUCCESS, 0)
        proc.send_signal(sig)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sim_dxl_refuses_a_bad_id():
    out = subprocess.run([sys.executable, "-m", "gonio", "sim-dxl", "--id", "300"], capture_output=True,
                         text=True, timeout=30)
    assert out.returncode == 2 and "--id 300" in out.stderr


@PTY_RETRY
def test_sim_dxl_late_replies_option():
    import time

    argv = [sys.executable, "-m", "gonio", "sim-dxl", "--late-ms", "300", "--late-count", "1"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        path = proc.stdout.readline().strip()
        port = PortHandler(path)
        assert port.openPort() and port.setBaudRate(57600)
        ph = PacketHandler(2.0)
        t0 = time.monotonic()
        _, comm, _ = ph.ping(port, 1)  # the SDK's default timeout is far below 300 ms: no reply in time
        assert comm != COMM_SUCCESS and time.monotonic() - t0 < 0.3
        time.sleep(0.4)
        port.clearPort()  # the late reply has arrived by now
        _, comm, _ = ph.ping(port, 1)  # only the first reply was late
        assert comm == COMM_SUCCESS
        port.closePort()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_sim_dxl_refuses_a_negative_delay():
    out = subprocess.run([sys.executable, "-m", "gonio", "sim-dxl", "--late-ms", "-5"], capture_output=True,
                         text=True, timeout=30)
    assert out.returncode == 2 and "--late-ms -5" in out.stderr

import subprocess
import sys
import time

from v2imap.cli import COMMANDS


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "v2imap", *args], capture_output=True, text=True)


def test_help_lists_every_command_quickly():
    start = time.perf_counter()
    proc = _run("--help")
    assert proc.returncode == 0
    for name in COMMANDS:
        assert name in proc.stdout
    # heavy libraries must not be imported by --help
    assert time.perf_counter() - start < 5.0


def test_version():
    proc = _run("--version")
    assert proc.returncode == 0 and "0." in proc.stdout


def test_unknown_command_is_usage_error():
    proc = _run("no-such-command")
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr


def test_help_imports_no_heavy_library():
    code = (
        "import sys\n"
        "from v2imap.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "heavy = [m for m in ('open3d', 'cv2', 'pycolmap', 'onnxruntime', 'numba', 'rosbags', 'matplotlib') if m in sys.modules]\n"
        "print('HEAVY:' + ','.join(heavy))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == "HEAVY:"

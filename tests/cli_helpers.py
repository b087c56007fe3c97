"""What the command-line tests share: calling ``flm-study`` in this process, and keeping
$FLM_EXU_CACHE as it was around each test. Import both into a test module (the fixture is
autouse there)."""

import pytest

from flm_exu.cli import main


@pytest.fixture(autouse=True)
def _keep_cache_environment(monkeypatch):
    """``run --cache DIR`` sets $FLM_EXU_CACHE in this process: undo it after each test."""
    from flm_exu.models.cms import default_cache_dir

    monkeypatch.setenv("FLM_EXU_CACHE", str(default_cache_dir()))


def call(capsys, *args):
    """``main(args)`` in this process: (exit status, stdout, stderr)."""
    try:
        code = main(list(args))
    except SystemExit as exc:          # argparse's own errors
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err

from gnnpolicy.process import set_process_defaults

set_process_defaults()  # before torch and MuJoCo load: OpenMP's thread waiting, off-screen rendering

import os
from contextlib import contextmanager
from pathlib import Path

import pytest
import torch


def last_wins(*overrides: str) -> list[str]:
    """A test's overrides after its helper's defaults: a key given again replaces the default
    (moved to the end; a recipe refuses a key given twice)."""
    merged: dict[str, str] = {}
    for arg in overrides:
        key = arg.split("=", 1)[0]
        merged.pop(key, None)
        merged[key] = arg
    return list(merged.values())


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


@pytest.fixture(autouse=True)
def _torch_threads():
    """A collector worker's env factory (built here in some tests) sets torch's threads: keep the
    suite's own for the tests after it."""
    threads = torch.get_num_threads()
    yield
    torch.set_num_threads(threads)


@pytest.fixture
def gl():
    """Skips a test that renders where no off-screen GL context starts, unless the CI asks that
    such tests run (GNNPOLICY_REQUIRE_GL=1, set by .ci/run): then it fails."""
    import mujoco

    from gnnpolicy.envs import reach
    from gnnpolicy.robots.reach_xml import arm_reach_xml

    try:
        reach.gl_renderer(mujoco.MjModel.from_xml_string(arm_reach_xml(8)), 8).close()
    except RuntimeError as err:
        if os.environ.get("GNNPOLICY_REQUIRE_GL") == "1":
            raise
        pytest.skip(f"no off-screen GL context here (MUJOCO_GL): {err}")


@pytest.fixture
def killed_after_checkpoint():
    """``with killed_after_checkpoint(frames): run()``: the run dies right after it writes the
    checkpoint at ``frames`` (as a SIGKILL there would leave it), and the block expects that."""
    from gnnpolicy.training import hooks

    class Killed(Exception):
        pass

    @contextmanager
    def killed(frames: int):
        save = hooks.save_checkpoint

        def save_then_die(state, path):
            save(state, path)
            if Path(path).name == "checkpoint.pt" and state["frames"] == frames:
                raise Killed

        hooks.save_checkpoint = save_then_die
        try:
            with pytest.raises(Killed):
                yield
        finally:
            hooks.save_checkpoint = save

    return killed


@pytest.fixture
def sigkilled_after_checkpoint(tmp_path):
    """``sigkilled_after_checkpoint(script, frames)``: the path of a script that runs the recipe
    ``script`` in its own process and SIGKILLs that process right after it writes the checkpoint
    at ``frames``, for a recipe run as a child process (``gnnpolicy.training.launch``)."""

    def wrapper(script, frames: int) -> Path:
        path = tmp_path / f"sigkilled_{Path(script).stem}_{frames}.py"
        path.write_text(
            "import os, runpy, signal, sys\n"
            "from pathlib import Path\n"
            "from gnnpolicy.process import set_process_defaults\n"
            "set_process_defaults()\n"
            "from gnnpolicy.training import hooks\n"
            "save = hooks.save_checkpoint\n"
            "def save_then_die(state, path):\n"
            "    save(state, path)\n"
            f"    if Path(path).name == 'checkpoint.pt' and state['frames'] == {frames}:\n"
            "        os.kill(os.getpid(), signal.SIGKILL)\n"
            "hooks.save_checkpoint = save_then_die\n"
            f"sys.argv[0] = {str(script)!r}\n"
            f"runpy.run_path({str(script)!r}, run_name='__main__')\n")
        return path

    return wrapper


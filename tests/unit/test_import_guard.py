"""dicpipe.correlate.import_guard: a module refused in one thread only."""

from __future__ import annotations

import subprocess
import sys
import textwrap

from dicpipe.correlate.import_guard import refused_in_this_thread


def test_the_refusal_holds_in_its_thread_and_ends_with_the_block():
    with refused_in_this_thread("dicpipe_no_such_probe_module"):
        with refused_in_this_thread("dicpipe_no_such_probe_module"):  # nested: still refused after the inner block
            pass
        try:
            import dicpipe_no_such_probe_module  # noqa: F401
        except ModuleNotFoundError as exc:
            assert "refused in this thread" in str(exc)
        else:
            raise AssertionError("the import was not refused")
    try:
        import dicpipe_no_such_probe_module  # noqa: F401, F811
    except ModuleNotFoundError as exc:
        assert "refused" not in str(exc)  # the usual error: the module does not exist


def test_another_thread_imports_the_module_meanwhile():
    # a fresh interpreter, where the probe module (tabnanny) is not imported yet: the loader thread is
    # refused it, and the main thread imports it while the loader still holds its refusal; with the module
    # hidden in sys.modules (the mechanism before) the main thread's import failed
    script = textwrap.dedent("""
        import sys, threading
        from dicpipe.correlate.import_guard import refused_in_this_thread
        assert "tabnanny" not in sys.modules
        refused, release, outcome = threading.Event(), threading.Event(), []

        def loader():
            with refused_in_this_thread("tabnanny"):
                try:
                    import tabnanny
                    outcome.append("loader imported it")
                except ImportError:
                    outcome.append("loader refused")
                refused.set()
                release.wait()

        thread = threading.Thread(target=loader)
        thread.start()
        refused.wait()
        import tabnanny
        outcome.append("main imported it")
        release.set()
        thread.join()
        print(",".join(outcome))
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "loader refused,main imported it"


def test_the_kernels_load_without_scipy_linalg():
    script = "import sys; import dicpipe.correlate.icgn_kernels; print('scipy.linalg' in sys.modules)"
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"

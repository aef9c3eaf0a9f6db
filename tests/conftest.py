"""Session set-up shared by every test file."""

from __future__ import annotations


def pytest_configure(config) -> None:  # noqa: ANN001 - pytest's Config
    """Compile the numba kernels into their on-disk cache once, before any test runs (in pytest-xdist's
    controller, before its workers start). On a fresh clone the cache is empty, and the first programs
    to start would each compile for seconds while other workers load the cores: enough to run out a
    companion's 10-s heartbeat wait in a test that is not about start-up."""
    if hasattr(config, "workerinput"):  # an xdist worker: the controller has done it
        return
    from controller.learning import irl_kernels
    from sitl_sim import kernels

    kernels.warm_up()
    irl_kernels.warm_up()
    irl_kernels.warm_up_model_free()

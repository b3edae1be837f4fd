"""Open3D missing on one rank: a run that needs it is refused on every rank, with the same
message, before any work (no rank left waiting in a collective the others never reach)."""

import pytest

from mpirecon.config import PoissonConfig, ReconstructionConfig
from mpirecon.errors import ConfigError
from mpirecon.poissonrecon import solve


@pytest.mark.mpi(min_size=2)
@pytest.mark.parametrize("config", [ReconstructionConfig(method="bpa"),
                                    ReconstructionConfig(poisson=PoissonConfig(solver="open3d"))],
                         ids=["bpa", "open3d"])
def test_open3d_missing_on_one_rank_refuses_the_run_on_every_rank(comm, monkeypatch, config):
    if comm.rank == comm.size - 1:
        monkeypatch.setattr(solve, "open3d_problem", lambda poisson=False: (
            "needs Open3D, which does not import here (No module named 'open3d')"))
        monkeypatch.setattr(solve, "open3d_installed", lambda poisson=False: False)
    with pytest.raises(ConfigError) as caught:
        solve.choose_solver(comm, config, None)
    messages = comm.allgather(caught.value.flag_message)
    assert len(set(messages)) == 1 and "No module named 'open3d'" in messages[0], messages
    comm.Barrier()  # every rank got here: none is stuck

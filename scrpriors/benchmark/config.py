"""Where `benchmark` computes its runs: the backend and, for Ray, the cluster and each run's share."""

from __future__ import annotations

from dataclasses import dataclass

from scrpriors.settings import check_settings, option_name, setting

BACKENDS = ("local", "ray")
DEFAULT_CPUS_PER_RUN = 2.0


@dataclass(frozen=True)
class BenchmarkConfig:
    """Where `benchmark` computes its runs."""

    backend: str = setting(
        "local", "'local': one run after another in this process; 'ray': each run a Ray task", choices=BACKENDS
    )
    address: str | None = setting(
        None, "--backend ray: the cluster's head, HOST:PORT, ray://HOST:PORT or auto; default: a Ray instance "
        "started on this machine"
    )
    cpus_per_run: float | None = setting(
        None, f"--backend ray: CPUs each run reserves (default: {DEFAULT_CPUS_PER_RUN:g}); a CUDA run also takes a GPU",
        above=0,
    )

    def __post_init__(self) -> None:
        check_settings(self)
        if self.backend != "ray":
            for name in ("address", "cpus_per_run"):
                if getattr(self, name) is not None:
                    raise ValueError(f"{option_name(name)} applies to --backend ray only")

"""Where a sweep's runs compute: here, one after another (one heavy run at a time on a small
machine), or as Ray tasks on a cluster, each run where its device is.

With Ray every node must see OUT and the scene folders at the same paths (a shared file
system): each task writes its run folder there itself, maps and reconstructions included,
and returns its result to the driver, which writes only the table."""

from __future__ import annotations

import logging
import socket
from pathlib import Path
from typing import Any, Protocol

import torch

from scrpriors.benchmark.config import DEFAULT_CPUS_PER_RUN
from scrpriors.benchmark.execute import execute_run, run_folder
from scrpriors.benchmark.runs import Run

logger = logging.getLogger(__name__)

CONNECT_TIMEOUT_S = 5.0
"""How long a Ray address may take to accept a connection before it is said not to answer."""
RAY_INSTALL = 'pip install "scrpriors[ray]"'


class Backend(Protocol):
    def run(self, runs: list[Run], out: Path) -> list[dict[str, Any]]:
        """Execute `runs` in `out`; their results in the order of `runs`."""


def _failed(run: Run, out: Path, error: BaseException) -> RuntimeError:
    return RuntimeError(f"run {run.id} failed (its folder: {run_folder(out, run.id)}): {error}")


class LocalBackend:
    """Every run in this process, one after another."""

    def run(self, runs: list[Run], out: Path) -> list[dict[str, Any]]:
        results = []
        for index, run in enumerate(runs):
            logger.info("run %d of %d: %s", index + 1, len(runs), run.id)
            try:
                results.append(execute_run(run, out))
            except (OSError, ValueError, RuntimeError) as error:
                raise _failed(run, out, error) from error
        return results


def import_ray() -> Any:
    try:
        import ray
    except ImportError as error:
        raise RuntimeError(f"--backend ray needs Ray, which is not installed: {RAY_INSTALL}") from error
    return ray


def check_address_answers(address: str) -> None:
    """Refuse a HOST:PORT (or ray://HOST:PORT) address where nothing accepts a connection,
    within seconds, rather than after Ray's own minute of retries."""
    host_port = address.removeprefix("ray://")
    host, _, port = host_port.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"--address {address}: expected HOST:PORT (the head's, e.g. 10.0.0.1:6379), ray://HOST:PORT "
                         "or auto")
    try:
        socket.create_connection((host, int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except OSError as error:
        raise RuntimeError(
            f"--address {address}: no Ray cluster answers there ({error.strerror or error}); start one with "
            "`ray start --head` on the head node and give its address, or leave --address out for a Ray "
            "instance on this machine"
        ) from None


class RayBackend:
    """Each run a Ray task: one GPU where the run's device is (or, for 'auto', where the
    cluster has one), else `cpus_per_run` CPUs. Connects on creation, so that a cluster that
    does not answer, or cannot place a run, stops the sweep before it starts."""

    def __init__(self, address: str | None, cpus_per_run: float, runs: list[Run]) -> None:
        self.ray = import_ray()
        self.cpus_per_run = cpus_per_run
        self.started = False
        if not self.ray.is_initialized():  # one already made in this process (a notebook, a test) is used
            if address not in (None, "auto"):
                check_address_answers(address)
            try:
                self.ray.init(address=address)
            except (ConnectionError, RuntimeError) as error:
                raise RuntimeError(f"--address {address}: Ray could not connect: {error}") from None
            self.started = True
        try:
            self._check_resources(runs)
        except BaseException:
            self.close()
            raise

    def _check_resources(self, runs: list[Run]) -> None:
        nodes = [node["Resources"] for node in self.ray.nodes() if node.get("Alive")]
        self.gpus = max((node.get("GPU", 0) for node in nodes), default=0)
        cpus = max((node.get("CPU", 0) for node in nodes), default=0)
        if self.cpus_per_run > cpus:
            raise ValueError(f"--cpus-per-run {self.cpus_per_run:g}: no node of the Ray cluster has that many CPUs "
                             f"(the largest has {cpus:g}); choose at most {cpus:g}")
        if self.gpus == 0 and any(run.device == "cuda" for run in runs):
            raise ValueError("device = \"cuda\" in the spec, but no node of the Ray cluster has a GPU; add GPU "
                             "nodes or set device = \"auto\" or \"cpu\"")

    def _resources(self, run: Run) -> dict[str, float]:
        on_gpu = run.device == "cuda" or (run.device == "auto" and self.gpus > 0)
        return {"num_cpus": self.cpus_per_run, "num_gpus": 1 if on_gpu else 0}

    def run(self, runs: list[Run], out: Path) -> list[dict[str, Any]]:
        ray = self.ray
        task = ray.remote(execute_run)
        pending = {task.options(**self._resources(run)).remote(run, Path(out).resolve()): run for run in runs}
        results = {}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                for reference in done:
                    run = pending.pop(reference)
                    try:
                        results[run.id] = ray.get(reference)
                    except ray.exceptions.RayError as error:  # the task's own error, or its worker's end
                        raise _failed(run, out, getattr(error, "cause", None) or error) from None
                    logger.info("run %d of %d finished: %s", len(results), len(runs), run.id)
        finally:
            for reference in pending:  # after a failure: what is left resumes when the sweep is run again
                ray.cancel(reference)
            self.close()
        return [results[run.id] for run in runs]

    def close(self) -> None:
        """Disconnect from (or stop) the Ray instance this backend started; one made before is left alone."""
        if self.started:
            self.ray.shutdown()
            self.started = False


def make_backend(name: str, address: str | None, cpus_per_run: float | None, runs: list[Run]) -> Backend:
    """The backend for `runs`, checked against them (a cluster is reached only when runs remain)."""
    if name == "local":
        if any(run.device == "cuda" for run in runs) and not torch.cuda.is_available():
            raise ValueError("device = \"cuda\" in the spec, but this machine has no CUDA device; set device = "
                             "\"auto\" or \"cpu\", or run where a GPU is")
        return LocalBackend()
    if not runs:
        return LocalBackend()  # nothing left to run: the table needs no cluster
    return RayBackend(address, DEFAULT_CPUS_PER_RUN if cpus_per_run is None else cpus_per_run, runs)

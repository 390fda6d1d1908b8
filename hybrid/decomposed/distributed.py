"""The ensembles' answers on Dask workers (``DecomposedSettings.scheduler``).

Every chain batch is split into ``n_workers`` chunks of ensembles; the chunks are sent to the
workers once, and each DP evaluation submits one task per chunk with its prices and gathers the
paths back. Everything else (the tree passes, the dual Newton system) stays in the client.
Whether it pays is measured in ``docs/decomposed.md``: a task's round trip and the paths it
returns (``T x edges x ensembles`` numbers) cost milliseconds, against DP evaluations of tens
of milliseconds per thousand ensembles.
"""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np

from hybrid.decomposed.chains import BatchResponse, ChainBatch
from hybrid.decomposed.reduced import Answer, ReducedProblem
from hybrid.decomposed.settings import DecomposedSettings


def subset(batch: ChainBatch, local: np.ndarray) -> ChainBatch:
    """The members ``local`` (positions in the batch) as a batch of their own."""
    return replace(
        batch, members=batch.members[local], items=[batch.items[i] for i in local],
        initial=batch.initial[:, local], n_devices=batch.n_devices[local],
        gamma_edges=batch.gamma_edges[:, :, local],
        gamma_source=None if batch.gamma_source is None else batch.gamma_source[:, :, local],
        gamma_scalar=None if batch.gamma_scalar is None else batch.gamma_scalar[local])


def respond(batch: ChainBatch, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a worker runs: the chunk's ``(value, rho, p)`` at prices ``xi`` ``(E', T)``."""
    response = batch.respond(xi)
    return response.value, response.rho, response.p


class Distributed:
    """A Dask client (and its local cluster) answering the ensembles of ``reduced``."""

    def __init__(self, reduced: ReducedProblem, settings: DecomposedSettings):
        # lazy: dask is loaded only for parallel runs
        from dask.distributed import Client, LocalCluster

        workers = settings.n_workers or os.cpu_count() or 1
        self.cluster = None
        if settings.scheduler == "local":
            self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1,
                                        processes=True, dashboard_address=":0")
            self.client = Client(self.cluster)
        else:
            self.client = Client(settings.scheduler)
        self.reduced = reduced
        self.chunks = []
        for batch in reduced.batches:
            parts = [part for part in np.array_split(np.arange(batch.size), workers)
                     if part.size]
            scattered = [self.client.scatter(subset(batch, part), broadcast=False)
                         for part in parts]
            self.chunks.append((batch, parts, scattered))

    def answer(self, xi: np.ndarray) -> Answer:
        """Every batch's DP at device prices ``xi`` ``(C, T)``, chunks on the workers."""
        submitted = []
        for batch, parts, scattered in self.chunks:
            prices = xi[batch.members]
            submitted.append([self.client.submit(respond, chunk, prices[part], pure=False)
                              for part, chunk in zip(parts, scattered)])
        responses = []
        for (batch, _, _), futures in zip(self.chunks, submitted):
            pieces = self.client.gather(futures)
            value, rho, p = (np.concatenate([piece[k] for piece in pieces], axis=-1)
                             for k in range(3))
            responses.append(BatchResponse(batch, xi[batch.members], value, rho, p))
        return Answer(responses, self.reduced.gather(responses))

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def distribute(reduced: ReducedProblem, settings: DecomposedSettings) -> Distributed:
    """Route ``reduced``'s DP evaluations through Dask; close the returned object when done."""
    distributed = Distributed(reduced, settings)
    reduced.answer = distributed.answer
    return distributed

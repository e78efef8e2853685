"""Fast CPU inference of a trained recogniser: frozen TorchScript graphs, one per input layout.

A single 40-frame window is a small tensor, so eager PyTorch spends most of its time dispatching a few
hundred small operators. Tracing the model in eval mode and freezing the graph (weights folded in,
operators fused) halves that. A trace records one path through the model: HGNN skips the views in
which a sequence is not seen, so a graph is kept per (batch size, number of sequences seen in each view)
and traced on first use.
The outputs equal the eager model's up to float rounding (checked in the tests).
"""

from __future__ import annotations

import warnings
from collections import OrderedDict

import torch
from torch import nn


class TracedRecogniser:
    """Callable like the model (``x``, ``mask`` -> logits), for inference only."""

    def __init__(self, model: nn.Module, max_graphs: int = 32):
        if max_graphs <= 0:
            raise ValueError(f"max_graphs must be positive, got {max_graphs!r}")
        self.model = model.eval()
        self.max_graphs = max_graphs
        self._graphs: OrderedDict[tuple, torch.jit.ScriptModule] = OrderedDict()
        self.traced = True

    def _key(self, x: torch.Tensor, mask: torch.Tensor) -> tuple:
        # HGNN packs the (sequence, view) pairs with an observed joint by view: the trace holds how many
        # pairs each view has (which sequence they belong to is computed when the graph runs)
        counts = tuple((mask.amax(dim=(2, 3)) > 0).sum(dim=0).tolist())
        return (tuple(x.shape), tuple(mask.shape), counts)

    @torch.no_grad()
    def __call__(self, x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        if not self.traced:
            return self.model(x, mask)
        key = self._key(x, mask)
        graph = self._graphs.get(key)
        if graph is None:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # the tracer's notes on the baked-in view choice
                    graph = torch.jit.freeze(torch.jit.trace(self.model, (x, mask), check_trace=False))
            except (RuntimeError, AttributeError):  # no TorchScript in this build: stay eager
                self.traced = False
                return self.model(x, mask)
            self._graphs[key] = graph
            if len(self._graphs) > self.max_graphs:
                self._graphs.popitem(last=False)
        else:
            self._graphs.move_to_end(key)
        return graph(x, mask)

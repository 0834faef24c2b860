"""Imported first by the scripts that run the authors' code on this stack (torch 2.13, no CUDA).
sample-factory's worker processes import the launching script again, so they get it too.

- Their transformer core puts its position ids on ``'cuda'`` by name at every forward pass (their
  ``srmt/model.py``, ``TransformerCore.forward``): ``Tensor.to`` reads a CUDA device as the CPU when
  CUDA is missing.
- Their checkpoints hold numpy scalars (sample-factory's ``best_performance``), which torch >= 2.6's
  ``weights_only`` loading refuses, so their loader returns None: numpy's scalar and dtype types are
  allowed (data, not code).
"""

import numpy as np
import torch

torch.serialization.add_safe_globals([np.core.multiarray.scalar, np.dtype, *{type(np.dtype(t)) for t in "fdil?"}])

if not torch.cuda.is_available():
    _tensor_to = torch.Tensor.to

    def _cuda_as_cpu(value):
        if isinstance(value, str) and value.startswith("cuda"):
            return "cpu"
        if isinstance(value, torch.device) and value.type == "cuda":
            return torch.device("cpu")
        return value

    def _to(self, *args, **kwargs):
        if "device" in kwargs:
            kwargs["device"] = _cuda_as_cpu(kwargs["device"])
        return _tensor_to(self, *(_cuda_as_cpu(a) for a in args), **kwargs)

    torch.Tensor.to = _to

"""Imported first by the scripts that run the authors' code on this stack (torch 2.13, no CUDA).
sample-factory's worker processes import the launching script again, so they get it too.

- Their transformer core puts its position ids on ``'cuda'`` by name at every forward pass (their
  ``srmt/model.py``, ``TransformerCore.forward``): ``Tensor.to`` reads a CUDA device as the CPU when
  CUDA is missing.
- Their checkpoints hold numpy scalars (sample-factory's ``best_performance``), which torch >= 2.6's
  ``weights_only`` loading refuses, so their loader returns None: numpy's scalar and dtype types are
  allowed (data, not code).
- Resuming a run (``--restart_behavior=resume``) replaces the config by sample-factory's ``AttrDict`` of
  the run's config.json, whose attributes live in its items, so ``vars(cfg)`` is empty; their
  ``Experiment(**vars(cfg))`` (``register_env.make_env`` and elsewhere) then builds the default experiment
  (the mazes, ``restart_behavior=overwrite``): the environment fails ("No map matching: mazes-.+") and the
  run folder is deleted. Here an ``AttrDict``'s ``__dict__`` is the dict itself, so ``vars`` sees it.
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


try:
    from sample_factory.utils.attr_dict import AttrDict
except ImportError:  # not in their stack: nothing to mend
    AttrDict = None
if AttrDict is not None:
    _dict_init = dict.__init__

    def _attr_dict_init(self, *args, **kwargs):
        _dict_init(self, *args, **kwargs)
        object.__setattr__(self, "__dict__", self)  # vars(cfg) is then cfg's items

    AttrDict.__init__ = _attr_dict_init
    AttrDict.__reduce__ = lambda self: (type(self), (dict(self),))  # copies and pickles rebuilt through __init__

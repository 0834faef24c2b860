"""Runs the authors' ``train.py`` (Aloriosa/srmt at c987bb4) unchanged on a machine without a GPU.

Their ``Experiment`` model has no ``device`` field, so ``--device=cpu`` on their command line is dropped
before sample-factory parses its own config, which then defaults to the GPU. This wrapper adds
``--device=cpu`` to the arguments sample-factory parses and then calls their ``main()`` with the command
line it was given (with ``--restart_behavior=resume`` passed on the same way, see ``_RESUME``). Their
transformer core also puts its position ids on ``'cuda'`` by name at every
forward pass (``srmt/model.py``, ``TransformerCore.forward``), which stops the inference worker at its
first batch on a machine without CUDA; where CUDA is missing, this wrapper makes ``Tensor.to`` read a
CUDA device as the CPU, in this process and in the workers sample-factory starts (they import this
module again). Run it from their checkout, with their virtual environment:

    cd $AUTHORS/srmt && $AUTHORS/venv/bin/python /path/to/benchmarks/authors/run_cpu.py --experiment=... ...
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import compat  # noqa: E402,F401  (their code on torch 2.13 without CUDA)

sys.path.insert(0, os.getcwd())  # their checkout: its srmt package and train.py

import srmt.training_utils as training_utils  # noqa: E402  (theirs, not this project's srmt)

_parse_full_cfg = training_utils.parse_full_cfg


# Their train.py gives sample-factory every setting as a parser default and only --env as an argument, so on
# --restart_behavior=resume the run's saved config.json overrides all of them, restart_behavior included,
# which the first start saved as "overwrite": sample-factory then deletes the run folder and starts over.
# A resume is therefore passed on as an argument too (arguments override the saved config).
_RESUME = [a for a in sys.argv[1:] if a == "--restart_behavior=resume"]


def _on_cpu(parser, argv=None):
    return _parse_full_cfg(parser, argv=[*(argv or []), "--device=cpu", *_RESUME])


training_utils.parse_full_cfg = _on_cpu

import train  # noqa: E402

if __name__ == "__main__":
    train.main()

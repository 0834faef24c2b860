"""srmt where the field's tools expect it: PettingZoo (``pettingzoo.py``), TorchRL (``torchrl.py``,
``torchrl_ippo.py``), ONNX (``onnx_export.py``), pogema-toolbox (``toolbox.py``) and Dask (``dask_sweep.py``).
Each module imports its tool only when used, so srmt installs without them."""

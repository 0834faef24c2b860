"""srmt where the field's tools expect it: PettingZoo (``pettingzoo.py``). Each module imports its tool
only when used, so srmt installs without them."""

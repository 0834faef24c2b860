"""IPPO with TorchRL on srmt's engine: ``python examples/torchrl_ippo.py --frames 2e6`` (needs torchrl).
The code is ``srmt/integrations/torchrl_ippo.py``."""

from srmt.integrations.torchrl_ippo import main

if __name__ == "__main__":
    main()

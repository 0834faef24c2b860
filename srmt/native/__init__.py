"""Native code shared by the engine and the models: the loader that builds the C kernels on first use
(``clib``) and the header of their parallel parts (``parts.h``). It belongs to neither ``srmt.envs``
nor ``srmt.models``, which both use it, so that the engine imports nothing from the models."""

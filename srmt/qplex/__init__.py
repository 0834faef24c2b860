"""QPLEX (Wang et al., ICLR 2021): value-based centralised training with a duplex dueling mixer, on our
batched engine. ``agent.py`` is the per-agent Q network that acts, ``mixer.py`` the centralised mixer
used only in training, ``replay.py`` the episode buffer and collector, ``learner.py`` the learner on the
run loop (``srmt.loop``).
"""

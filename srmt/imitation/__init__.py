"""Imitation of a centralised planner: behaviour cloning on the expert's own rollouts, then DAgger (the
learner's rollouts, every state labelled by the expert, trained on the aggregate of all rounds).
``config.py`` holds its settings, ``buffer.py`` the aggregate of labelled rounds, ``learner.py`` the
learner on the run loop (``srmt.loop``)."""

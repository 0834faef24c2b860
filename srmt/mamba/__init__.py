"""MAMBA (Egorov & Shpilman, AAMAS 2022): model-based MARL whose world model lets agents communicate
through attention over the agent axis; actor and critic learn in imagined rollouts of it.

``networks.py`` holds the world model, actor and critic, ``agent.py`` the acting network (what
checkpoints hold and evaluation runs), ``replay.py`` the sequence buffer, ``learner.py`` the learner on
the run loop (``srmt.loop``).
"""

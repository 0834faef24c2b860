"""The scripted baselines' names, importable without torch (the command line's choices)."""

# srmt eval --scripted NAME -> the algorithm its records carry
SCRIPTED_NAMES = {
    "path_following": "PathFollowing",
    "pibt": "PIBT",
    "pibt-ordered": "PIBT-ordered",
    "pibt-follower": "PIBT-follower",
    "random": "Random",
}

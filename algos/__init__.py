"""Learning: networks, replay, RLPD, DrQ, VICE, behaviour cloning (see DESIGN.md).

Nothing here imports `envs`: algorithms see observation pytrees and specs only.
"""

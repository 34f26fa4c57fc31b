"""Watch a policy live: one robot on the CPU backend, its attention on the terrain, in MuJoCo's window
(:mod:`glad_rl.viewer.native`) or a browser (:mod:`glad_rl.viewer.browser`, Viser).

:class:`~glad_rl.viewer.session.PlaySession` steps the env and the agent and reads the evaluation's
attention probe; :func:`~glad_rl.viewer.loop.run_loop` paces it in real time and hands its frames to a
viewer. The command is ``glad-play`` (``recipes/play.py``).
"""

"""Drive against the planner: a person at the keyboard drives one car of a scene (issue 37).

``python -m jaxplan.play --workdir=WD [--scenario=interaction|curved|random]
[--planner=learned|rule-based|IDM+MOBIL] [--style=moderate]`` (see :mod:`jaxplan.play.__main__`
and docs/play.md). The parts:

* :mod:`jaxplan.play.control`: the keys and what they command (a smooth acceleration, a lane);
  a scripted key source for tests and CI;
* :mod:`jaxplan.play.session`: the loop: the project's env stepped one decision at a time with
  the human car's command (``EnvState.human``), shown at every planning period ``T_p``, recorded
  as a :class:`jaxplan.evaluation.human.Drive`;
* :mod:`jaxplan.play.render`: the picture (pygame, on a window or an off-screen surface).
"""

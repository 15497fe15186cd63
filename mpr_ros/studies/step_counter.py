"""The Ray actor that a study's runs report their env steps to (mpr_ros.studies.run.RayPool).

It has a module of its own, importing nothing, because Ray's actor process imports the module of the
actor's class: from mpr_ros.studies.run it would load torch and the learners, seconds of CPU taken from the
runs beside it on a small cluster.
"""


class StepCounter:
    """Env steps reported since the last ``take``."""

    def __init__(self):
        self._steps = 0

    def add(self, n: int) -> None:
        self._steps += n

    def take(self) -> int:
        n, self._steps = self._steps, 0
        return n

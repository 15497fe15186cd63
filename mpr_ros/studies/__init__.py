"""The studies of the paper, one module per env on one run loop.

``run`` holds the loop of one run (Algorithm 1 and the test protocol) and the runner of a study's runs;
``push``, ``keep`` and ``football`` hold what differs per env; ``config`` the StudyConfig; ``folders`` the
results folder. The Football shooter pool's training (``football_pool_train``), its report
(``football_report``) and their command (``football_pool``) sit here too. The command line of the studies is
mpr_ros.study (the ``study`` console script).
"""

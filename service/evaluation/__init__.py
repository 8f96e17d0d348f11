"""The simulation benchmark (issue #7): ``ffhflow eval-sim``.

Per object and trial: a random settled pose on the table, one rendered partial view, 100
grasps per method through the serving pipeline, ranking, the pipeline's collision check, and
the first executable of the top 20 run in the PyBullet lift test. ``docs/evaluation.md``
describes the protocol, the outputs and every number of the report.
"""

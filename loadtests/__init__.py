"""Open-loop load tests of the grasp service (issue #6): ``python -m loadtests --help``."""

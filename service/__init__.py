"""FFHFlow grasp service for the DLR-HIT Hand II.

Subpackages: ``hand`` (our hand model), ``geometry`` (grasps, frames, point clouds, BPS),
``pipeline`` (framework-free serving stages; ``collision`` is the only importer of fcl).
"""

__version__ = "0.1.0"

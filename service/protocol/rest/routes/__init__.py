"""One router per resource: grasps, models, validations, and the OIP ``/v2`` endpoints."""

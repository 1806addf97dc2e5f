"""The service tests' stand-ins for ``plan_mission`` and the upload: the suite's shared ones (tests/support/plans.py).

Kept under this name so the API tests import them where they always did; one set of fixture plans for
the whole suite lives in ``tests.support.plans``.
"""

from tests.support.plans import quick_plan, quick_upload

__all__ = ["quick_plan", "quick_upload"]

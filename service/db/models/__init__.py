"""Every ORM module, imported so ``Base.metadata`` (and so Alembic) sees every table.

Each engineer adds one import line for their module here.
"""

from service.db.base import Base
from service.db.models import auth, ml, study

__all__ = ["Base", "auth", "ml", "study"]

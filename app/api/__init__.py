"""One router per resource: schema, runs (REST batch jobs), live (dashboard sessions)."""

"""One router per resource: health and metrics, policies, sessions."""

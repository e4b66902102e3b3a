"""Prefect flows: thin wrappers, each task calling one library function.

Importing the package turns off what Prefect would otherwise send out of the machine: a
flow run with no ``PREFECT_API_URL`` starts a temporary server, whose telemetry service
called home (an ERROR line in every log here, which has no network) and whose UI fetched
promotional content. A value the user has set is kept."""

import os

QUIET = {"PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1",
         "PREFECT_SERVER_UI_SHOW_PROMOTIONAL_CONTENT": "false"}
for _key, _value in QUIET.items():
    os.environ.setdefault(_key, _value)

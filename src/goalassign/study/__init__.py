"""Human studies: the paper's worlds played by people in the browser (``goalassign study``).

``config`` (the study file), ``create`` (the study folder and links), ``store``
(SQLite, one transaction per answer), ``answers`` (what a task shows, answer
validation), ``app`` (the Starlette application), ``scoring`` (answers walked
like strategies, report rows), ``report`` and ``export`` (CSV out and in).
Starlette and uvicorn are imported only by ``app`` and the ``serve`` command.
"""

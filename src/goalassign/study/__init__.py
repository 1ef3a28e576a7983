"""Human studies: the paper's worlds played by people in the browser (``goalassign study``).

``config`` (the study file), ``create`` (the study folder, links and attention-check
worlds), ``store`` (SQLite, one transaction per answer, schema migrations and damage
checks), ``answers`` (what a task shows, answer validation, client times, practice
feedback, attention checks), ``pages`` (the consent Markdown, the ringed agent image,
the join link's pages), ``app`` (the Starlette application), ``scoring`` (answers walked
like strategies, report rows), ``report`` and ``export`` (CSV out and in).
Starlette and uvicorn are imported only by ``app`` and the ``serve`` command.
"""

"""The app's use cases without HTTP: plain functions over a SQLAlchemy session.

Survey: :mod:`~app.services.participants` (start, token, resume, progress),
:mod:`~app.services.responses` (answers, completion, playback events),
:mod:`~app.services.loads` (the clips' loads and holds that assignment reads),
:mod:`~app.services.assignment`, :mod:`~app.services.practice`, :mod:`~app.services.questions`,
:mod:`~app.services.clips` (manifest import), :mod:`~app.services.exports`,
:mod:`~app.services.dashboard`, :mod:`~app.services.simulate` (simulated raters). Models:
:mod:`~app.services.fits` (refit, stored fits), :mod:`~app.services.models` (which model a spec
names), :mod:`~app.services.planner` (planner requests). The command line's jobs:
:mod:`~app.services.feature_tables`, :mod:`~app.services.rendering`,
:mod:`~app.services.fitting`, :mod:`~app.services.navigation`, :mod:`~app.services.study`,
:mod:`~app.services.traffic`, :mod:`~app.services.validation`, :mod:`~app.services.demo`,
:mod:`~app.services.liveness`. Request bodies are in :mod:`app.schemas`.

Service functions take their options as keyword arguments (after the session or the paths
they work on), return what they made and report progress through callbacks: they never print.
Some still parse a command's option text (``--size``, ``--scenarios``, comma lists) and name the
option in their errors; those parsers belong in the commands.
"""

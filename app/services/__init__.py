"""The app's use cases without HTTP: plain functions over a SQLAlchemy session.

Survey: :mod:`~app.services.participants` (start, token, resume, progress),
:mod:`~app.services.responses` (answers, completion, playback events),
:mod:`~app.services.loads` (the clips' loads and holds that assignment reads),
:mod:`~app.services.assignment`, :mod:`~app.services.practice`, :mod:`~app.services.questions`,
:mod:`~app.services.clips` (manifest import), :mod:`~app.services.exports`,
:mod:`~app.services.dashboard`, :mod:`~app.services.simulate` (simulated raters). Models:
:mod:`~app.services.fits` (refit, stored fits), :mod:`~app.services.models` (which model a spec
names), :mod:`~app.services.planner` (planner requests). Request bodies are in
:mod:`app.schemas`.
"""

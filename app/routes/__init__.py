"""The REST API's routers, one per concern; :func:`app.api.create_app` composes them.

``sessions`` (list, get, delete, annotations, undo / redo), ``uploads`` (``POST /api/sessions`` and its size
limit), ``results`` (extraction, plan, simulation, exports), ``page`` (``/studio`` and the page's own routes,
per browser tab), ``dataset`` (the store as a dataset).
"""

"""The HTTP API: the FastAPI app over the service, its request and response bodies, and the HTTP edge.

May import the service and everything below it, and the console (which it mounts).

What lives where:

- ``app``: ``create_app``, which only assembles: the lifespan (the service, the console, the
  metrics registry), the middleware, the exception handlers, the console's routes and ours;
- ``routes/``: one :class:`~fastapi.APIRouter` per resource (machine, moves, gains, telemetry,
  runs, experiments, identify, metrics, faults, the pages), included in a fixed order, which is
  also the OpenAPI document's;
- ``deps``: what routes depend on: the service, the writer's token (``Actor``), the stop button
  anyone may press (``Stopper``), the metrics registry, and the console's hooks;
- ``refusals``: the one table from a refusal's reason to its HTTP status; ``handlers``: the
  exception handlers that answer with it, and the audit of writes refused at the edge;
- ``schemas``: the API's own shapes (path ids, the error body, the telemetry subscription); the
  request bodies the service acts on are :mod:`server.service.requests`;
- ``rows``: trace rows as JSON; ``prometheus``: the collector behind ``/metrics``;
- ``body_limit``, ``security_headers``: ASGI middleware; ``edge``: uvicorn's HTTP protocol with
  bounds on headers, bodies, timeouts and connections;
- ``state_server``: the process in front of uvicorn that answers ``GET /api/state`` (rendered by
  ``state_doc``) and passes the rest on; ``state_process``: the API process's handle on it
  (started early by ``serve``); ``http_wire``: HTTP framing both it and the edge use.
"""

"""Mapping fits over REST (DESIGN §10): refit on demand, list, fetch, figures, paper model.

Every route is a researcher route (``Authorization: Bearer <TDBM_ADMIN_TOKEN>`` or the
dashboard cookie; a refit with the cookie also needs the page's CSRF token). The work is in
:mod:`app.services.fits`; a :class:`~analysis.mapping.MappingError` (too few responses, a
constant rating or feature, an unknown feature name ...) is a 422 whose ``detail`` is the usual
list, with the reason as ``msg``, and a :class:`~analysis.errors.FitNotFoundError` a 404 (both
answered by the app's handler, ``app.main.ERROR_STATUS``). A refit runs in a heavy-work
process (app.heavy), so the participants' requests never wait behind it.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Query, Request, status
from fastapi.responses import Response

from analysis.mapping import FitParams
from app.api.deps import AdminDep, AdminWriteDep, SessionDep
from app.heavy import worker_sessionmaker
from app.schemas.fits import FitRequest
from app.services import fits as service

router = APIRouter(tags=["mapping"])

#: A fit id in the path: the database's integer range (a larger number is a 422, not a 500).
FitId = Annotated[int, Path(ge=1, le=2**31 - 1)]


#: Statuses of the researcher routes besides their success and 422 (OpenAPI).
ADMIN_ERRORS: dict[int | str, dict[str, Any]] = {
    401: {"description": "no admin token, a wrong one, or no live dashboard session"},
    429: {"description": "too many failed authentications from this client (Retry-After)"},
}


def refit_in_worker(params: FitParams) -> dict[str, Any]:
    """Refit in a heavy-work process (its own database session); a MappingError comes back to
    the request (it pickles) and is answered by the app's handler."""
    with worker_sessionmaker()() as session:
        return service.refit(session, params=params)


@router.post(
    "/fits",
    status_code=status.HTTP_201_CREATED,
    responses={
        **ADMIN_ERRORS,
        403: {"description": "dashboard cookie without the page's CSRF token"},
        503: {"description": "every heavy-work process is busy (Retry-After)"},
    },
)
async def create_fit(
    _admin: AdminWriteDep, request: Request, body: FitRequest | None = None
) -> dict[str, Any]:
    """Refit from every stored response; store the fit with its figures; return it."""
    params = (body or FitRequest()).params()  # MappingError: e.g. an unknown feature name
    payload: dict[str, Any] = await request.app.state.heavy.run(refit_in_worker, params)
    return payload


@router.get("/fits", responses=ADMIN_ERRORS)
def list_fits(_admin: AdminDep, session: SessionDep) -> list[dict[str, Any]]:
    """Every stored fit, newest first (summary lines; the payload is at ``url``)."""
    return service.fit_summaries(session)


@router.get("/fits/latest", responses={**ADMIN_ERRORS, 404: {"description": "no fit stored yet"}})
def latest_fit(_admin: AdminDep, session: SessionDep) -> dict[str, Any]:
    return service.latest_fit_payload(session)


@router.get("/fits/{fit_id}", responses={**ADMIN_ERRORS, 404: {"description": "no such fit"}})
def get_fit(fit_id: FitId, _admin: AdminDep, session: SessionDep) -> dict[str, Any]:
    return service.fit_payload(session, fit_id=fit_id)


@router.get(
    "/fits/{fit_id}/figures/{name}.png",
    response_class=Response,
    responses={
        200: {"content": {"image/png": {}}},
        **ADMIN_ERRORS,
        404: {"description": "no such fit or figure"},
    },
)
def get_figure(fit_id: FitId, name: str, _admin: AdminDep, session: SessionDep) -> Response:
    png = service.figure_png(session, fit_id=fit_id, name=name)
    return Response(png, media_type="image/png", headers={"Cache-Control": "private, max-age=3600"})


@router.get("/models/paper-2018", responses=ADMIN_ERRORS)
def paper_model(
    _admin: AdminDep,
    session: SessionDep,
    scaling: Literal["reference", "clips"] = Query(
        "reference",
        description="'reference': p5/p95 of the sample traffic (committed); 'clips': "
        "re-based on the clips imported into this database",
    ),
) -> dict[str, Any]:
    """The built-in model of the paper's eqs. 6-8 (same shape as a fit)."""
    return service.paper_model_payload(session, scaling=scaling)

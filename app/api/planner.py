"""Placeholder router until this part of the API is written."""

from fastapi import APIRouter

router = APIRouter()

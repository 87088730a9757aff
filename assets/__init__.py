"""Thin Dagster asset definitions: each reads its inputs, calls the library, writes files and metadata."""

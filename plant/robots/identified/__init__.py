"""Identified decoupled joint models (TOML), written by ``smcspo identify``; a package so they ship as package data."""

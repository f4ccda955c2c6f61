"""Reporting: tables from run folders."""

"""The csfilter web app: the live dashboard (viser scene + Plotly charts) and the REST API.

A thin face on :mod:`csfilter`: no science is computed here.
"""

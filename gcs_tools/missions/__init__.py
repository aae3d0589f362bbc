"""The bundled missions (package data; ``missions/`` in the repository is a link to here).

Found with ``importlib.resources`` (gcs_tools.commands.missions), so an installed package flies
them from any folder; ``MARSCOAX_MISSIONS=DIR`` points the tools at another folder first.
"""

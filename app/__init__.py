"""The application layer: the ``agilesight`` command line (``cli`` and one ``cli_<command>`` module per
command group), the demo and the rerun viewer. It sits above every domain and nothing below imports it."""

"""One module per ``quadpayload`` subcommand (``add_arguments`` and ``run``)."""

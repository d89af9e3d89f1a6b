def main() -> None:  # placeholder until the CLI lands
    raise SystemExit("semal-plugin: CLI not yet built")

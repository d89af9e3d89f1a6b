"""The `semal-plugin label` commands (cli/main.py's LabelServe, LabelExport, LabelImport)."""

from __future__ import annotations

from rich.console import Console

from .session import open_labelling, step_summary


def label_command(cmd, console: Console) -> None:
    kind = type(cmd).__name__
    if kind == "LabelServe":
        from .server import check_port

        check_port(cmd.port)  # before the run is opened, so that a bad flag is what the error names
    lab = open_labelling(cmd.run, cmd.round)
    if kind == "LabelServe":
        from .server import LabelServer

        # the address at once, the scene loads behind it; without --round the page follows the run
        server = LabelServer(lab, cmd.host, cmd.port, follow=cmd.round is None, lazy=True)
        console.print(f"{step_summary(lab)}; open {server.url} (Ctrl+C stops; every change is saved at once)", soft_wrap=True, markup=False)
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            lab = server.lab  # the step served last
            console.print(f"stopped; {step_summary(lab)}; go on with `semal-plugin run --resume {lab.run.path}`", soft_wrap=True, markup=False)
        finally:
            server.server_close()
        if server.load_error is not None:  # serve_forever returned because the scene did not load
            raise server.load_error
    elif kind == "LabelExport":
        from .transfer import export_step

        out = export_step(lab, cmd.output)
        console.print(f"exported labelling step {lab.step} ({len(lab.labeller.frames)} frames) to {out}; label PNGs back as manifest.json says, "
                      f"then `semal-plugin label import --run {lab.run.path} --labels FOLDER`", soft_wrap=True, markup=False)
    else:
        from .transfer import import_step

        r = import_step(lab, cmd.labels)
        text = f"recorded {len(r['frames'])} frames; {step_summary(lab)}"
        if r["missing"]:
            text += f"; no label file for {', '.join(r['missing'])} (their regions keep what they had)"
        if r["ignored"]:
            text += f"; ignored {', '.join(r['ignored'])} (no training frame has that name)"
        console.print(text, soft_wrap=True, markup=False)

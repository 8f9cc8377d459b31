"""The page's controls: their construction and which of them can act now.

:func:`build_controls` makes every GUI handle (folders, buttons, sliders, the
camera panel's images and plots) and returns them in one :class:`Controls`;
the app binds their callbacks. :meth:`Controls.apply` enables and disables
them from an :class:`~app.gui.state.Availability` (the rule itself is the pure
function :func:`app.gui.state.availability`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .plots import TRACK_SERIES
from .state import BUTTONS, Availability

__all__ = [
    "COLOUR_ALL",
    "DISP_LABELS",
    "DOF_LABELS",
    "SAMPLINGS",
    "VIEWS",
    "Controls",
    "build_controls",
    "parse_dofs",
    "trials_label",
]

#: Range slider label and its unit in SI per slider unit, per DOF.
DOF_LABELS = {
    "x": ("x range (± mm)", 1e-3),
    "y": ("y range (± mm)", 1e-3),
    "z": ("z range (± mm)", 1e-3),
    "theta": ("theta range (± deg)", math.pi / 180),
    "rx": ("rx range (± deg)", math.pi / 180),
    "ry": ("ry range (± deg)", math.pi / 180),
    "rz": ("rz range (± deg)", math.pi / 180),
}
DISP_LABELS = {
    "x": ("Displacement x (mm)", 1e-3),
    "y": ("Displacement y (mm)", 1e-3),
    "z": ("Displacement z (mm)", 1e-3),
    "theta": ("Displacement theta (deg)", math.pi / 180),
    "rx": ("Displacement rx (deg)", math.pi / 180),
    "ry": ("Displacement ry (deg)", math.pi / 180),
    "rz": ("Displacement rz (deg)", math.pi / 180),
}
#: Choices of the "View" control: what the 3-D camera frames.
VIEWS = ("both", "rig", "manifold")
#: Choices of "Sampling": the paper's tensor grid, or scrambled Sobol points (any number of DOFs).
SAMPLINGS = ("grid", "sobol")
#: "Colour by" of the eigenspace view: |q| over every DOF, or one DOF's signed value.
COLOUR_ALL = "|q| (all DOFs)"


def parse_dofs(text: str, robot: str) -> tuple[str, ...]:
    """The DOFs typed in the "DOFs" field ("x, y, theta") for ``robot``; ValueError if bad."""
    import rig

    dofs = tuple(d.strip() for d in str(text).replace(";", ",").split(",") if d.strip())
    have = rig.ROBOT_DOFS.get(robot, ())
    if not dofs:
        raise ValueError(f"DOFs: name at least one of {', '.join(have)}")
    bad = [d for d in dofs if d not in have]
    if bad:
        raise ValueError(f"DOFs: the {robot} has no DOF {bad[0]!r} (its DOFs: {', '.join(have)})")
    if len(set(dofs)) != len(dofs):
        raise ValueError(f"DOFs: {', '.join(dofs)} names a DOF twice")
    return dofs


def trials_label(n: int) -> str:
    """The batch button's label for ``n`` trials (it follows the "Trials" field)."""
    return f"Run {n} trial{'s' if n != 1 else ''}"


@dataclass
class Controls:
    """Every GUI handle of the page (viser handles; shared by all browser tabs)."""

    status_md: Any
    progress: Any
    progress_md: Any
    buttons: dict[str, Any]
    scene_dropdown: Any
    robot_dropdown: Any
    dofs_text: Any
    upload: Any
    range_sliders: dict[str, Any]
    grid_number: Any
    sampling_dropdown: Any
    samples_number: Any
    follow_number: Any
    window_number: Any
    dims_number: Any
    cluster_text: Any
    model_path_text: Any
    random_check: Any
    robust_check: Any
    disp_sliders: dict[str, Any]
    trials_number: Any
    speed_slider: Any
    realtime_check: Any
    view_dropdown: Any
    colour_dropdown: Any
    camera_image: Any
    window_image: Any
    recon_image: Any
    spectrum_plot: Any
    hist_plot: Any
    summary_md: Any
    track_plot: Any
    settings: list[Any] = field(default_factory=list)
    learnability_image: Any = None  # the learnability report (app.gui.learnability_view)

    def apply(self, a: Availability) -> None:
        """Enable exactly the controls that can act in ``a``."""
        for label in BUTTONS:
            self.buttons[label].disabled = not a.enabled(label)
        for handle in self.settings:
            handle.disabled = not a.settings
        user_disp = not self.random_check.value
        for handle in self.disp_sliders.values():
            handle.disabled = not (a.enabled("Position") and user_disp)
        self.random_check.disabled = not a.enabled("Position")
        self.speed_slider.disabled = not a.settings
        self.trials_number.disabled = not a.settings
        self.model_path_text.disabled = not a.settings

    def show_dofs(self, dofs: tuple[str, ...]) -> None:
        """Show the range and displacement sliders of ``dofs`` only."""
        for dof, h in self.range_sliders.items():
            h.visible = dof in dofs
        for dof, h in self.disp_sliders.items():
            h.visible = dof in dofs

    def set_learning(
        self,
        dofs: tuple[str, ...],
        half_range: tuple[float, ...],
        grid: int,
        window_px: int,
        dims: int,
        *,
        sampling: str = "grid",
        samples: int | None = None,
        follow_px: int = 0,
    ) -> None:
        """Set the learning controls (ranges in SI units: m, rad)."""
        self.show_dofs(dofs)
        self.dofs_text.value = ", ".join(dofs)
        for dof, hr in zip(dofs, half_range, strict=True):
            self.range_sliders[dof].value = round(hr / DOF_LABELS[dof][1], 3)
        self.grid_number.value = int(grid)
        self.sampling_dropdown.value = sampling
        if samples is not None:
            self.samples_number.value = int(samples)
        self.follow_number.value = int(follow_px)
        self.follow_number.visible = sampling != "grid"
        self.window_number.value = int(window_px)
        self.dims_number.value = int(dims)
        self.show_colour_choices(dofs)

    def show_colour_choices(self, dofs: tuple[str, ...]) -> None:
        """The eigenspace view's "Colour by" choices for a model over ``dofs``."""
        choices = (COLOUR_ALL, *dofs)
        if tuple(self.colour_dropdown.options) != choices:
            self.colour_dropdown.options = choices
            self.colour_dropdown.value = COLOUR_ALL


def build_controls(server: Any, options: Any) -> Controls:
    """Make the page's controls (no callbacks bound) with ``options``' initial values."""
    from viser import uplot

    import rig

    gui = server.gui
    d = rig.scene_defaults(options.scene)
    gui.add_markdown(
        "**eigenservo** — learn an object's appearance from the hand camera, then position "
        "and track by appearance alone (Nayar, Murase & Nene)."
    )
    status_md = gui.add_markdown("Starting…")
    # Not animated: the striped animation repaints the panel continuously (about 0.1 core
    # of a software-rendering browser, measured), even at 0 %.
    progress = gui.add_progress_bar(0.0, animated=False)
    progress_md = gui.add_markdown(" ")
    buttons: dict[str, Any] = {}

    with gui.add_folder("Scene and learning set-up"):
        scene_dropdown = gui.add_dropdown("Scene", rig.SCENES, initial_value=options.scene)
        robot_dropdown = gui.add_dropdown(
            "Robot",
            rig.ROBOTS,
            initial_value=options.robot,
            hint="the arm carrying the camera: scara (x, y, z, theta) or arm6, a six-axis "
            "arm (also rx, ry, rz about the camera's axes)",
        )
        dofs_text = gui.add_text(
            "DOFs",
            ", ".join(d.dofs),
            hint="the displacements to learn, comma-separated: x, y, z, theta and, on the "
            "arm6, rx, ry, rz",
        )
        upload = gui.add_upload_button(
            "Upload mesh",
            hint="An OBJ/STL/PLY/GLB part to learn instead, or a ZIP of an OBJ with its MTL "
            "and texture images (kept in the files folder)",
        )
        range_sliders: dict[str, Any] = {}
        h0s = dict(zip(d.dofs, d.half_range, strict=True))
        for dof, (label, unit) in DOF_LABELS.items():
            h0 = h0s.get(dof)
            range_sliders[dof] = gui.add_slider(
                label,
                min=0.5,
                max=30.0,
                step=0.5,
                initial_value=round(h0 / unit, 3) if h0 is not None else 10.0,
                visible=dof in d.dofs,
            )
        grid_number = gui.add_number(
            "Grid size", options.grid or d.grid, min=3, max=129, step=1, hint="samples per DOF"
        )
        sampling_dropdown = gui.add_dropdown(
            "Sampling",
            SAMPLINGS,
            initial_value="grid",
            hint="grid: Grid size samples per DOF (the paper); sobol: Samples scattered "
            "points over the box, for 4 to 6 DOFs",
        )
        samples_number = gui.add_number(
            "Samples",
            1024,
            min=16,
            max=70000,
            step=1,
            hint="learning images of a sobol set",
            visible=False,
        )
        follow_number = gui.add_number(
            "Follow margin",
            0,
            min=0,
            max=128,
            step=4,
            hint="pixels: the window follows the object within this margin (the camera "
            "renders the window plus it on each side); 0: a fixed window",
            visible=False,
        )
        window_number = gui.add_number(
            "Window size", options.window_px or d.window_px, min=16, max=512, step=8, hint="pixels"
        )
        dims_number = gui.add_number(
            "Eigenspace dims", options.dims or d.dims, min=1, max=64, step=1
        )
        cluster_text = gui.add_text(
            "Cluster",
            "",
            hint="empty: this machine's process pool; local[:N] or tcp://HOST:PORT: "
            "acquisition and PCA on a Dask cluster (Collect then also trains)",
        )

    with gui.add_folder("Learn"):
        for label in ("Collect learning images", "Cancel", "Train"):
            buttons[label] = gui.add_button(label, disabled=True)
        model_path_text = gui.add_text(
            "Model file", options.model_path, hint="a file name in the viewer's files folder"
        )
        for label in ("Save model", "Load model"):
            buttons[label] = gui.add_button(label, disabled=True)

    with gui.add_folder("Position"):
        random_check = gui.add_checkbox(
            "Random displacement",
            True,
            hint="off: displace by the sliders below (or drag the gizmo at the desired pose)",
        )
        robust_check = gui.add_checkbox(
            "Robust projection",
            False,
            hint="locate with outlier rejection (occluders, highlights): slower; an "
            "untrusted image is not acted on. Used by Position, the trials and tracking",
        )
        disp_sliders: dict[str, Any] = {}
        for dof, (label, _unit) in DISP_LABELS.items():
            disp_sliders[dof] = gui.add_slider(
                label,
                min=-30.0,
                max=30.0,
                step=0.1,
                initial_value=0.0,
                disabled=True,
                visible=dof in d.dofs,
            )
        buttons["Position"] = gui.add_button("Position", disabled=True)
        buttons["Insert"] = gui.add_button(
            "Insert", disabled=True,
            hint="from where the hand is: the taught approach, then the peg (hole-slot) or "
            "the chip (pcb) inserted in physics at 0.1 mm clearance",
        )  # fmt: skip
        trials_number = gui.add_number("Trials", options.trials, min=1, max=100000, step=1)
        buttons["Run trials"] = gui.add_button(trials_label(int(options.trials)), disabled=True)

    with gui.add_folder("Track"):
        speed_slider = gui.add_slider(
            "Turntable speed (cm/s)", min=0.0, max=10.0, step=0.1, initial_value=5.0
        )
        realtime_check = gui.add_checkbox(
            "Real time",
            True,
            hint="pace the simulation to the wall clock (off: as fast as it runs)",
        )
        for label in ("Start tracking", "Stop tracking"):
            buttons[label] = gui.add_button(label, disabled=True)

    with gui.add_folder("View"):
        view_dropdown = gui.add_dropdown(
            "View",
            VIEWS,
            initial_value="both",
            hint="what the 3-D camera frames: the robot and object, the manifold, or both",
        )
        colour_dropdown = gui.add_dropdown(
            "Colour by",
            (COLOUR_ALL, *d.dofs),
            initial_value=COLOUR_ALL,
            hint="the manifold's colour: the displacement's size over all DOFs, or one "
            "DOF's signed value (blue - to red +); with more than three DOFs the manifold "
            "is the learning projections as points on the three leading eigenvectors",
        )

    # Camera window panel.
    cam_panel = gui.add_panel()
    with cam_panel.add_tab("Camera window"):
        camera_image = gui.add_image(
            np.zeros((96, 128, 3), np.uint8),
            label="Live camera (learning window outlined)",
            format="jpeg",
        )
        window_image = gui.add_image(
            np.zeros((64, 64), np.uint8),
            label="Normalised window (the model's input: prefilter, then eq. 3)",
            format="png",
        )
        recon_image = gui.add_image(
            np.zeros((64, 64), np.uint8), label="Eigenspace reconstruction", format="png"
        )
    with cam_panel.add_tab("Plots"):
        learnability_image = gui.add_image(
            np.full((40, 320, 3), 255, np.uint8),
            label="Learnability per DOF (after collecting; measured after a batch)",
            format="png",
        )
        spectrum_plot = gui.add_uplot(
            (np.arange(1.0, 3.0), np.zeros(2)),
            (uplot.Series(label="k"), uplot.Series(label="λk / Σλ", stroke="#3b5bdb", width=2)),
            title="Eigenvalue spectrum",
            scales={"x": uplot.Scale(time=False), "y": uplot.Scale(distr=3)},
            aspect=1.6,
        )
        hist_plot = gui.add_uplot(
            (np.array([0.0, 1.0]), np.zeros(2), np.zeros(2), np.zeros(2)),
            (
                uplot.Series(label="translation error (mm)"),
                uplot.Series(label="trials", stroke="#e8590c", fill="rgba(232,89,12,0.3)", width=1),
                uplot.Series(label="mean", stroke="#1c7ed6", width=2),
                uplot.Series(label="p95", stroke="#2f9e44", width=2, dash=(6.0, 4.0)),
            ),
            title="Positioning error histogram (mm)",
            scales={"x": uplot.Scale(time=False)},
            axes=(
                uplot.Axis(label="translation error (mm)"),
                uplot.Axis(label="trials"),
            ),
            aspect=1.6,
        )
        summary_md = gui.add_markdown("No batch yet.")
        colors = ("#1c7ed6", "#1c7ed6", "#2f9e44", "#2f9e44", "#ae3ec9", "#ae3ec9", "#e03131")
        series = [uplot.Series(label="t (s)")]
        for (name, unit_name), c in zip(TRACK_SERIES, colors, strict=True):
            s = uplot.Series(label=f"{name} ({unit_name})", stroke=c, width=1.5)
            if name.startswith("desired"):
                s["dash"] = (6.0, 4.0)
            if name == "distance error":
                s["scale"] = "error"  # its own axis: 0.1 mm beside 100 mm positions
            series.append(s)
        track_plot = gui.add_uplot(
            tuple(np.zeros(2) for _ in range(len(series))),
            tuple(series),
            title="Tracking: desired (dashed) vs actual; distance error on the right axis",
            scales={"x": uplot.Scale(time=False), "error": uplot.Scale(auto=True)},
            axes=(
                uplot.Axis(label="t (s)"),
                uplot.Axis(label="position (mm, deg)"),
                uplot.Axis(
                    scale="error", side=1, label="distance error (mm)", grid={"show": False}
                ),
            ),
            aspect=1.2,
        )
    cam_panel.dock_left()
    cam_panel.set_width(340)
    settings = [
        scene_dropdown,
        robot_dropdown,
        dofs_text,
        upload,
        grid_number,
        sampling_dropdown,
        samples_number,
        follow_number,
        window_number,
        dims_number,
        cluster_text,
        *range_sliders.values(),
    ]
    return Controls(
        status_md=status_md,
        progress=progress,
        progress_md=progress_md,
        buttons=buttons,
        scene_dropdown=scene_dropdown,
        robot_dropdown=robot_dropdown,
        dofs_text=dofs_text,
        upload=upload,
        range_sliders=range_sliders,
        grid_number=grid_number,
        sampling_dropdown=sampling_dropdown,
        samples_number=samples_number,
        follow_number=follow_number,
        window_number=window_number,
        dims_number=dims_number,
        cluster_text=cluster_text,
        model_path_text=model_path_text,
        random_check=random_check,
        robust_check=robust_check,
        disp_sliders=disp_sliders,
        trials_number=trials_number,
        speed_slider=speed_slider,
        realtime_check=realtime_check,
        view_dropdown=view_dropdown,
        colour_dropdown=colour_dropdown,
        camera_image=camera_image,
        window_image=window_image,
        recon_image=recon_image,
        spectrum_plot=spectrum_plot,
        hist_plot=hist_plot,
        summary_md=summary_md,
        track_plot=track_plot,
        settings=settings,
        learnability_image=learnability_image,
    )

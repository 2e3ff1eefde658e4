"""The star sensor: optics, detector and read-out, as one frozen dataclass.

Defaults are the paper's sensor as the reproduction reconstructs it: its Table 1
(20 deg FOV, 1024 x 1024 px of 18 um, f = 51.957 mm, 25 um rms spot radius), and
for what the paper does not give (aperture, QE, noise, ADC, read-out) documented
values of a real 18 um / 1024^2 star-tracker-class detector (see the README),
with the ADC gain of the reproduction's one calibration (11.0 e-/DN) and the
rolling-shutter row time of windowed tracking.  ``render`` + ``extract`` at the
paper's conditions therefore see the sensor of ``starsmear reproduce``.

Other sensors ship as TOML files in ``sim/sensors/`` and are selected by name
(:func:`sensor_path`, :meth:`Sensor.load`): ``paper`` (these defaults),
``global-shutter`` (no rolling shutter), ``has2-100ke`` (the detector's 100 ke-
full well on the 12 bits, 24.4 e-/DN).

Units are in the field names; change a sensor with ``dataclasses.replace``.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import StarsmearError

__all__ = ["Sensor", "sensor_path", "SENSOR_NAMES"]


@dataclass(frozen=True, kw_only=True)
class Sensor:
    """A star sensor.

    Geometry
    --------
    width_px, height_px : int
        Detector size in pixels (columns, rows).
    pixel_pitch_um : float
        Pixel pitch.
    focal_length_mm : float
        Effective focal length.
    principal_x_px, principal_y_px : float or None
        Principal point in pixel coordinates (0-based, pixel centres at
        integers).  ``None`` means the detector centre, ``(width - 1) / 2``.
    k1, k2, k3 : float
        Brown-Conrady radial distortion coefficients on normalised
        (focal-length = 1) image coordinates.
    p1, p2 : float
        Brown-Conrady tangential (decentring) coefficients.

    Optics and photometry
    ---------------------
    psf_rms_radius_um : float
        rms radius of the static spot, sqrt(<r^2>); for a circular Gaussian
        sigma = rms_radius / sqrt(2).
    aperture_diameter_mm : float
        Entrance-pupil diameter (phi of eq 2).
    optics_transmission : float
        Throughput of the optics (0-1), flat over the band.
    qe_curve : str
        Name of the bundled detector QE curve (see ``sim.photometry``).
    rho_e_per_s_m2 : float or None
        If set, the constant electron density rho_e of eq (2)
        (photo-electrons per second per m^2 of aperture for a V = 0 star),
        used instead of the black-body path.

    Detector and read-out
    ---------------------
    full_well_e : float
        Full-well capacity Q of eq (3).
    adc_bits : int
        ADC resolution m of eq (3); gain = Q / 2^m electrons per grey level.
    adc_bias_dn : float
        Constant offset added before quantisation (grey levels).
    read_noise_e : float
        Gaussian read noise (rms electrons).
    dark_current_e_per_s : float
        Mean dark current per pixel.
    background_e_per_px_per_s : float
        Sky / stray-light background per pixel.
    prnu_rms : float
        Photo-response non-uniformity (rms of the multiplicative gain map).
    dsnu_rms_e_per_s : float
        Dark-signal non-uniformity (rms of the per-pixel dark current).
    hot_pixel_fraction : float
        Fraction of pixels that are hot.
    hot_pixel_e_per_s : float
        Extra dark current of a hot pixel.
    cosmic_rate_per_cm2_s : float
        Rate of cosmic-ray / proton hits on the detector.
    row_readout_us : float
        Rolling-shutter row time; 0 means a global shutter.
    fpn_seed : int
        Seed of the fixed patterns (PRNU, DSNU, hot pixels): one sensor, the
        same patterns in every frame.
    """

    # geometry (paper Table 1)
    width_px: int = 1024
    height_px: int = 1024
    pixel_pitch_um: float = 18.0
    focal_length_mm: float = 51.957
    principal_x_px: float | None = None
    principal_y_px: float | None = None
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    # optics and photometry
    psf_rms_radius_um: float = 25.0  # paper, section 3.1
    # f/1.4 at f = 51.96 mm, the lens speed of a flown 1024^2 x 18 um APS star tracker
    # (SSTL Rigel-L: 47.7 mm f/1.4, SSTL star-tracker FAQ); the paper gives no aperture
    aperture_diameter_mm: float = 37.1
    # multi-element AR-coated refractive optics + baffle window (typical value, assumption)
    optics_transmission: float = 0.75
    # HAS2 QE x fill factor (sim.photometry: curve shape from the datasheet figure,
    # 400-900 nm average 0.33)
    qe_curve: str = "has2"
    rho_e_per_s_m2: float | None = None
    # detector and read-out: ON Semi / Cypress HAS2 (NOIH2SM1000A / CYIH1SM1000AA-HHCS)
    # datasheet figures at 25 C as recalled -- verify against the datasheet (see README note)
    # the charge Q on the 2^12 grey levels of eq (3): 45 ke-, i.e. an ADC gain of
    # 11.0 e-/DN (CALIBRATED on the paper's headline cell, Table 5 / simple / 3.1 deg/s /
    # 50 ms, to its extraction rate 0.97: the paper's false-star test works in grey levels;
    # range 30-100 ke-, the camera's programmable gain up to the HAS2's ~100 ke- full well;
    # experiments/calibrate.py: 45.3 ke- at 40 frames).  Above 45 ke- a pixel saturates (4095 DN).
    full_well_e: float = 45_000.0
    adc_bits: int = 12  # HAS2 on-chip ADC: 12 bit
    # black level: keeps the dark sky (~1.5 DN at 24 e-/DN) and its noise clear of the 0 DN
    # clip, as a star-tracker camera does (an assumption of ours; the paper is silent)
    adc_bias_dn: float = 100.0
    # HAS2 temporal noise ~75 e- rms and dark signal ~3200 e-/s at 25 C (as recalled) are
    # NOT yet the defaults: the extractor tests are tuned to these values (see report)
    read_noise_e: float = 30.0
    dark_current_e_per_s: float = 200.0
    # night sky at a dark ground site, V ~ 21.5 mag/arcsec^2, through these optics
    # (71.5" pixels, V = 0 -> 1.6e7 e-/s): ~200 e-/px/s
    background_e_per_px_per_s: float = 500.0  # brighter than that: ground test near a city
    prnu_rms: float = 0.01  # HAS2 local PRNU: below ~1 % rms
    dsnu_rms_e_per_s: float = 20.0  # dark-signal non-uniformity, 10 % of the mean (assumption)
    hot_pixel_fraction: float = 0.0
    hot_pixel_e_per_s: float = 20_000.0
    # 0: the paper's data are a ground test (muons ~0.003 hits per 50 ms frame); ~5 in LEO
    cosmic_rate_per_cm2_s: float = 0.0
    # rolling shutter of windowed tracking: the HAS2-class CMOS exposes and reads row by row;
    # in tracking mode it reads only the rows of the windows (13 windows x ~30 rows of ~30 px
    # at a ~10 MHz pixel rate plus ~1 us per row: ~2 ms from the first row to the last),
    # i.e. ~2 us per detector row on average (a full-frame read-out, ~100 us per row, is not
    # what a tracker does at 10 Hz).  An estimate from that arithmetic, not a datasheet value.
    row_readout_us: float = 2.0
    fpn_seed: int = 0

    # ------------------------------------------------------------ validation
    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.name == "qe_curve":
                if not isinstance(value, str) or not value:
                    raise StarsmearError("sensor: qe_curve must be a non-empty string")
                continue
            if value is None:
                if f.name in ("principal_x_px", "principal_y_px", "rho_e_per_s_m2"):
                    continue
                raise StarsmearError(f"sensor: {f.name} must be a number, not empty")
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise StarsmearError(
                    f"sensor: {f.name} must be a number, got {value!r}")
            if not math.isfinite(value):
                raise StarsmearError(f"sensor: {f.name} must be finite, got {value!r}")
        ints = ("width_px", "height_px", "adc_bits", "fpn_seed")
        for name in ints:
            if int(getattr(self, name)) != getattr(self, name):
                raise StarsmearError(f"sensor: {name} must be a whole number")
        positive = ("width_px", "height_px", "pixel_pitch_um", "focal_length_mm",
                    "psf_rms_radius_um", "aperture_diameter_mm", "full_well_e")
        for name in positive:
            if getattr(self, name) <= 0:
                raise StarsmearError(
                    f"sensor: {name} must be positive, got {getattr(self, name)!r}")
        non_negative = ("read_noise_e", "dark_current_e_per_s", "background_e_per_px_per_s",
                        "prnu_rms", "dsnu_rms_e_per_s", "hot_pixel_e_per_s",
                        "cosmic_rate_per_cm2_s", "row_readout_us", "adc_bias_dn", "fpn_seed")
        for name in non_negative:
            if getattr(self, name) < 0:
                raise StarsmearError(
                    f"sensor: {name} must not be negative, got {getattr(self, name)!r}")
        for name in ("optics_transmission", "hot_pixel_fraction"):
            if not 0 <= getattr(self, name) <= 1:
                raise StarsmearError(f"sensor: {name} must lie in [0, 1]")
        if not 1 <= self.adc_bits <= 16:
            raise StarsmearError("sensor: adc_bits must be 1 to 16 (uint16 output)")
        if self.rho_e_per_s_m2 is not None and self.rho_e_per_s_m2 <= 0:
            raise StarsmearError("sensor: rho_e_per_s_m2 must be positive when set")
        if self.prnu_rms >= 0.5:
            raise StarsmearError("sensor: prnu_rms must be below 0.5")
        half_diag = math.atan(math.hypot(self.width_px, self.height_px) / 2
                              / self.focal_length_px)
        if half_diag >= math.radians(80):
            raise StarsmearError("sensor: field of view too wide for a pinhole camera "
                                 "(half-diagonal must be below 80 deg)")

    # ------------------------------------------------------------ derived
    @property
    def focal_length_px(self) -> float:
        """Focal length in pixels."""
        return self.focal_length_mm * 1e3 / self.pixel_pitch_um

    @property
    def pixel_angle_rad(self) -> float:
        """Angular size of one pixel at the principal point (delta of eq 4)."""
        return self.pixel_pitch_um * 1e-3 / self.focal_length_mm

    @property
    def cx_px(self) -> float:
        """Principal point, x (column)."""
        return (self.width_px - 1) / 2 if self.principal_x_px is None else self.principal_x_px

    @property
    def cy_px(self) -> float:
        """Principal point, y (row)."""
        return (self.height_px - 1) / 2 if self.principal_y_px is None else self.principal_y_px

    @property
    def has_distortion(self) -> bool:
        return any(v != 0.0 for v in (self.k1, self.k2, self.k3, self.p1, self.p2))

    @property
    def psf_sigma_px(self) -> float:
        """Gaussian sigma of the static spot in pixels (rms radius / sqrt 2)."""
        return self.psf_rms_radius_um / math.sqrt(2.0) / self.pixel_pitch_um

    @property
    def adc_gain_e_per_dn(self) -> float:
        """Electrons per grey level, Q / 2^m (eq 3)."""
        return self.full_well_e / 2 ** self.adc_bits

    @property
    def max_dn(self) -> int:
        """Saturation grey level, 2^m - 1."""
        return 2 ** self.adc_bits - 1

    @property
    def half_fov_x_rad(self) -> float:
        """Half field of view across the columns (from the principal point, no distortion)."""
        return math.atan(self.width_px / 2 / self.focal_length_px)

    @property
    def half_diagonal_rad(self) -> float:
        """Half angle of the detector diagonal (no distortion)."""
        return math.atan(math.hypot(self.width_px, self.height_px) / 2 / self.focal_length_px)

    # ------------------------------------------------------------ I/O
    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_mapping(cls, values: dict) -> Sensor:
        """A sensor from a mapping of field names; unknown keys are an error."""
        names = cls.field_names()
        for key in values:
            if key not in names:
                close = difflib.get_close_matches(key, names, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise StarsmearError(f"sensor: unknown key {key!r}{hint}")
        kwargs = {}
        for f in dataclasses.fields(cls):
            if f.name not in values:
                continue
            v = values[f.name]
            if f.name in ("width_px", "height_px", "adc_bits", "fpn_seed") and isinstance(v, float):
                if v != int(v):
                    raise StarsmearError(f"sensor: {f.name} must be a whole number, got {v!r}")
                v = int(v)
            kwargs[f.name] = v
        return cls(**kwargs)

    @classmethod
    def load(cls, name_or_path: str | Path | None) -> Sensor:
        """The sensor of a shipped name (:data:`SENSOR_NAMES`) or of a TOML file; None: the
        defaults."""
        return cls() if name_or_path is None else cls.from_toml(sensor_path(name_or_path))

    @classmethod
    def from_toml(cls, path: str | Path) -> Sensor:
        """Load a sensor from a TOML file.

        Keys are the field names, at top level or inside a ``[sensor]``
        table; fields not given keep their defaults.
        """
        from ..core.tomlfile import read_toml

        path = Path(path)
        data = read_toml(path, kind="sensor")
        if "sensor" in data:
            extra = set(data) - {"sensor"}
            if extra:
                raise StarsmearError(f"sensor file {path}: unexpected top-level keys "
                                     f"{sorted(extra)} beside [sensor]")
            data = data["sensor"]
        try:
            return cls.from_mapping(data)
        except StarsmearError as exc:
            raise StarsmearError(f"{path}: {exc}") from None

    def to_mapping(self) -> dict:
        """The fields as a plain dict (None values dropped), e.g. for FITS headers."""
        return {k: v for k, v in dataclasses.asdict(self).items() if v is not None}


#: the sensors shipped in sim/sensors/ (``--sensor NAME``)
SENSOR_NAMES = ("paper", "global-shutter", "has2-100ke")


def sensor_path(name_or_path: str | Path) -> Path:
    """The TOML file of a shipped sensor name, or the path given (a name is a word without a
    path separator or a ``.toml`` suffix)."""
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or "\\" in text or Path(text).exists():
        return Path(text)
    if text not in SENSOR_NAMES:
        close = difflib.get_close_matches(text, SENSOR_NAMES, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise StarsmearError(f"unknown sensor {text!r}{hint}; shipped: {', '.join(SENSOR_NAMES)}, "
                             "or a path to a SENSOR.toml file")
    from importlib import resources

    return Path(str(resources.files("starsmear.sim").joinpath(f"sensors/{text}.toml")))

"""lightslab: ambient and diffuse light fields for rendering dynamic scenes."""

__version__ = "0.1.0"

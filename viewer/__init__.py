"""The browser viewer (installed as ``splatrig.viewer``)."""

"""Fitting an atmosphere to measurements: sky samples, the sun's position, photographs.

* `fit.samples`: `SkySamples`, the table of sky radiance samples every fit consumes, and its
  CSV reader/writer (plus a reader for the Kider et al. 2014 Cornell measurements).
* `fit.sun_position`: the sun's zenith and compass azimuth from a time and a place (NREL SPA).
* `fit.photo`: turning a photograph (HDR or 8-bit) into sky samples: finding the sun, masking
  everything that is not clear sky, and drawing samples spread over the sky.
"""

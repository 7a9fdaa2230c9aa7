"""Matching and the registry: the [`StereoMatcher`][vpp4dc.matching.matcher.StereoMatcher] protocol
(``matcher``), the pluggy hooks (``hookspecs``), plugin discovery and the factories
(``registry``), the core's own registrations (``default_plugins``) and the description of
exported models (``model_description``)."""

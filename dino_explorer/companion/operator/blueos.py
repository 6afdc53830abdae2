"""What BlueOS and Cockpit read to list the page: ``/register_service`` and the Cockpit extras.

BlueOS (bluerobotics/BlueOS, core/services/helper/main.py): the helper scans the TCP ports that
listen on every address (``0.0.0.0``/``::``; it skips 22, 80, 2770, 5201, 5555, 5777, 6021, 7000,
8554 and the ports of its own services), asks ``GET /`` (1 s timeout, any answer but 400 marks a
web service) and then ``GET /register_service``, parsed as ``ServiceMetadata``: name,
description, icon, company, version, webpage, api (all strings), optional
``works_in_relative_paths`` and ``extras`` (str -> str). Its sanitized name is the name lower-cased
with everything but ``a-z0-9`` removed, and with relative paths it proxies
``/extensionv2/<sanitized>/`` to the port (upgrade headers passed, so the WebSocket works).

Cockpit (bluerobotics/cockpit, src/libs/blueos.ts, src/libs/blueos/schemas.ts) fetches
``<service base> + extras["cockpit"]`` and parses it with ``ExtrasJsonSchema`` as it is (camelCase
keys, no key conversion): ``targetCockpitApiVersion``, ``targetSystem``, ``widgets`` (name,
iframeUrl, iconUrl or iframeIcon, ``useExtensionPathAsBaseUrl``: the iframe URL is then relative
to ``/extensionv2/<sanitized>``) and ``actions`` (id, name, type ``http-request`` with name, url,
method, headers, urlParams, body). Neither document ever carries the HTTP token: both are served
without it (BlueOS's helper has none to send).
"""

from __future__ import annotations

import re
from importlib.metadata import PackageNotFoundError, version
from typing import Any

NAME = "DINO Explorer"
COCKPIT_EXTRAS = "/cockpit_extras.json"
COCKPIT_API = "1.0.0"
RESEND_LAST = 5  # captures the Cockpit action asks to resend


def package_version() -> str:
    try:
        return version("dino-explorer")
    except PackageNotFoundError:
        return "0"


def sanitized(name: str) -> str:
    """BlueOS's sanitized service name: its proxy path is ``/extensionv2/<this>/``."""
    return re.sub(r"[^a-z0-9]", "", name.lower())


def register_service() -> dict[str, Any]:
    return {
        "name": NAME,
        "description": "Surprise triggers of the DINO-Explorer companion: live trace, where in the image, clips",
        "icon": "mdi-eye-circle-outline",
        "company": "DINO-Explorer",
        "version": package_version(),
        "webpage": "",
        "api": "",
        "works_in_relative_paths": True,
        "extras": {"cockpit": COCKPIT_EXTRAS},
    }


def cockpit_extras() -> dict[str, Any]:
    ver = package_version()
    base = "http://{{ vehicle-address }}/extensionv2/" + sanitized(NAME)  # Cockpit fills in the address
    return {
        "targetCockpitApiVersion": COCKPIT_API,
        "targetSystem": "Cockpit",
        "widgets": [
            {
                "name": NAME,
                "iframeUrl": "/",
                "iframeIcon": "/static/icon.svg",
                "useExtensionPathAsBaseUrl": True,
                "version": ver,
            }
        ],
        "actions": [
            {
                "id": "dino-explorer-resend-captures",
                "name": "DINO: resend the last captures",
                "type": "http-request",
                "version": ver,
                "config": {
                    "name": "DINO: resend the last captures",
                    "url": base + "/api/resend_captures",
                    "method": "POST",
                    "headers": {},
                    "urlParams": {"last": str(RESEND_LAST)},
                    "body": "",
                },
            }
        ],
    }

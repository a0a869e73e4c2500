#!/bin/sh
# Save a PNG of each desk-app view into docs/screenshots/ under a real X server (Xvfb).
set -e
PY=${PY:-.venv/bin/python}
if ! command -v Xvfb >/dev/null 2>&1; then
    echo "screenshots: Xvfb is missing. Install Debian's xvfb package: sudo apt-get install -y xvfb" >&2
    exit 2
fi
# Qt 6.5+ needs libxcb-cursor0 (and the other xcb libraries) for its X11 plugin
if ! ldconfig -p 2>/dev/null | grep -q libxcb-cursor.so.0; then
    echo "screenshots: Qt's X11 plugin needs libxcb-cursor0: sudo apt-get install -y libxcb-cursor0 libxkbcommon-x11-0" >&2
    exit 2
fi
DISPLAY_NUM=${SCREENSHOT_DISPLAY:-:99}
Xvfb "$DISPLAY_NUM" -screen 0 1600x1000x24 -nolisten tcp >/dev/null 2>&1 &
XPID=$!
trap 'kill $XPID 2>/dev/null || true' EXIT INT TERM
sleep 1
if ! kill -0 $XPID 2>/dev/null; then
    echo "screenshots: Xvfb did not start on $DISPLAY_NUM (another server there? set SCREENSHOT_DISPLAY)" >&2
    exit 2
fi
DISPLAY="$DISPLAY_NUM" QT_QPA_PLATFORM=xcb "$PY" scripts/screenshots.py "$@"

#!/usr/bin/python3
"""test-console.py — the operator console in a real browser.

btfd runs as a real process on loopback (the tiny preset, a fast simulated
clock); headless Chromium, driven by Selenium, uses the page as an operator
would. Every check reads the outcome from btfd's REST API or from an
independent judge (test-api-truth's own expansion of the result and its own
rendering of the material), never from the page's own idea of it.

  test-console.py BTFD TRUTH_HELPER SHOTS_DIR [BTF_EMU]

Cases, in order: the page loads clean (no console error, no failed request,
under 300 kB, first paint under 1 s); a bad n_s shows the API's message at
the field; a scan submitted through the form is followed to completed, with
the progress and the error plot moving from the event stream; pause, resume
and abort (with its confirmation); queue reorder and clear; a batch; the
result viewer (its pictures checked pixel by pixel against the judge, and
changing with the LED clicked); the score against the judge's; keyboard-only
use of the main actions; the token flow; a btfd restart mid-scan survived;
with BTF_EMU (a build with the Modbus backend), the "dome may be lit" alarm
shown while btf-emu, the dome, is stopped, and gone once it answers again.
Screenshots go to SHOTS_DIR. Exit 0 pass, 1 fail. Chromium, chromedriver and
python3-selenium are Debian packages that scripts/deps installs: without
them this test fails, it does not skip.
"""
import json
import os
import re
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
import zlib

try:
    from selenium import webdriver
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.support.ui import Select
except ImportError:
    print("FAIL: python3-selenium is missing (scripts/deps installs it)", file=sys.stderr)
    sys.exit(1)

BTFD, TRUTH, SHOTS = sys.argv[1], sys.argv[2], sys.argv[3]
EMU = sys.argv[4] if len(sys.argv) > 4 else None
T = tempfile.mkdtemp(prefix="btfd-console.")
LOG = os.path.join(T, "btfd.log")
TOKEN = "console-test-token-0123456789"
procs = []
driver = None
checks = 0


def ok(msg):
    global checks
    checks += 1
    print("ok:", msg, flush=True)


def fail(msg):
    print("FAIL:", msg, file=sys.stderr, flush=True)
    try:
        with open(LOG) as f:
            print("--- last lines of the btfd log:", file=sys.stderr)
            print("".join(f.readlines()[-25:]), file=sys.stderr)
        if driver:
            driver.save_screenshot(os.path.join(SHOTS, "failure.png"))
            for e in driver.get_log("browser")[-20:]:
                print("browser:", e, file=sys.stderr)
    except Exception as e:  # the report must not hide the failure
        print("(while reporting:", e, ")", file=sys.stderr)
    sys.exit(1)


def cleanup():
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait()
    if driver:
        driver.quit()
    shutil.rmtree(T, ignore_errors=True)


def write_conf(path, tokens=False, rig=""):
    with open(path, "w") as f:
        f.write("[daemon]\nlog_level = info\n")
        if tokens:
            f.write(f"tokens = {TOKEN}\n")
        f.write("[rig]\nsim.time_scale = 0.12\n" + rig)
        if tokens and not rig:  # and a camera that goes dark: a scan with a warning
            f.write("fault = camera.dark@4:1\n")
        f.write(""
                "[defaults]\npreset = tiny\nselect_trials = 200\nselect_time_s = 0\n"
                "class = leather\n")


def start_btfd(conf, port=0):
    """Starts btfd and waits for its "listening on" line; returns the port."""
    before = os.path.getsize(LOG) if os.path.exists(LOG) else 0
    log = open(LOG, "a")
    p = subprocess.Popen([BTFD, "--config", conf, "--state-dir", os.path.join(T, "state"),
                          "--listen", f"127.0.0.1:{port}"], stdout=log, stderr=log)
    procs.append(p)
    for _ in range(400):
        with open(LOG) as f:
            f.seek(before)
            m = re.search(r"listening on 127\.0\.0\.1:(\d+)", f.read())
        if m:
            return p, int(m.group(1))
        if p.poll() is not None:
            fail("btfd exited during start")
        time.sleep(0.05)
    fail("btfd did not start listening")


def stop(p):
    p.kill()
    p.wait()


class Api:
    def __init__(self, port, token=None):
        self.base = f"http://127.0.0.1:{port}"
        self.token = token

    def call(self, method, path, body=None):
        req = urllib.request.Request(self.base + path, method=method)
        if self.token:
            req.add_header("Authorization", "Bearer " + self.token)
        data = None
        if body is not None:
            data = json.dumps(body).encode()
            req.add_header("Content-Type", "application/json")
        try:
            with urllib.request.urlopen(req, data, timeout=10) as r:
                raw = r.read()
                return r.status, (json.loads(raw) if r.headers.get_content_type() ==
                                  "application/json" else raw), r.headers
        except urllib.error.HTTPError as e:
            raw = e.read()
            try:
                return e.code, json.loads(raw), e.headers
            except ValueError:
                return e.code, raw, e.headers

    def get(self, path):
        return self.call("GET", path)[1]

    def scan(self, sid):
        return self.get(f"/api/v1/scans/{sid}")


def abort(api, sid):
    """Aborts a scan: 202 whether it runs or still prepares its defaults, 409
    once it has ended."""
    st, r, _ = api.call("POST", f"/api/v1/scans/{sid}/abort")
    if st != 202 and not (st == 409 and r["error"]["code"] == "conflict"):
        fail(f"abort of {sid}: {st} {r}")


def wait(cond, timeout, what):
    t0 = time.time()
    last = None
    while time.time() - t0 < timeout:
        try:
            last = cond()
            if last:
                return last
        except Exception as e:  # a page mid-update; try again
            last = e
        time.sleep(0.1)
    fail(f"timed out ({timeout} s) waiting for {what} (last: {last!r})")


def text(id_):
    return driver.find_element(By.ID, id_).text


def png_pixels(data):
    """8-bit RGB non-interlaced PNG -> (width, height, bytes), by the spec."""
    if data[:8] != b"\x89PNG\r\n\x1a\n":
        fail("not a PNG")
    pos, idat, w = 8, b"", None
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        if kind == b"IHDR":
            w, h, depth, ctype, _, _, interlace = struct.unpack(">IIBBBBB", body)
            if depth != 8 or ctype != 2 or interlace:
                fail("PNG is not 8-bit RGB non-interlaced")
        elif kind == b"IDAT":
            idat += body
        pos += 12 + n
    raw, stride, out, prev = zlib.decompress(idat), w * 3, bytearray(), bytearray(w * 3)
    for y in range(h):
        f, line = raw[y * (stride + 1)], bytearray(raw[y * (stride + 1) + 1:(y + 1) * (stride + 1)])
        for i in range(stride):
            a = line[i - 3] if i >= 3 else 0
            b, c = prev[i], prev[i - 3] if i >= 3 else 0
            if f == 1:
                line[i] = (line[i] + a) & 255
            elif f == 2:
                line[i] = (line[i] + b) & 255
            elif f == 3:
                line[i] = (line[i] + (a + b) // 2) & 255
            elif f == 4:
                p = a + b - c
                pa, pb, pc = abs(p - a), abs(p - b), abs(p - c)
                line[i] = (line[i] + (a if pa <= pb and pa <= pc else b if pb <= pc else c)) & 255
        out += line
        prev = line
    return w, h, bytes(out)


def median(v):
    s = sorted(x for x in v if x == x)
    n = len(s)
    return (s[n // 2] if n % 2 else 0.5 * (s[n // 2 - 1] + s[n // 2])) if n else float("nan")


def tonemap(v, exposure):
    """core/image.c's curve, written out again."""
    out = []
    for x in v:
        if not x > 0:
            out.append(0)
            continue
        y = x * exposure
        t = (y / (1 + y)) ** (1 / 2.2)
        out.append(min(255, int(255 * t + 0.5)))
    return out


def heat(rel):
    import math
    stops = [(0, 0, 0), (40, 60, 200), (210, 40, 40), (250, 210, 40), (255, 255, 255)]
    t = 0 if rel <= 1e-3 else 1 if rel >= 1 else (math.log10(rel) + 3) / 3
    p = t * 4
    i = 3 if p >= 4 else int(p)
    f = p - i
    return [round(stops[i][k] + f * (stops[i + 1][k] - stops[i][k])) for k in range(3)]


def img_pixels(id_):
    """The RGB bytes an <img> of the page shows, read back through a canvas
    at its natural size (the page's CSP lets nothing fetch its blob: URL,
    not even this test)."""
    rgba = driver.execute_script(
        "const im = document.getElementById(arguments[0]);"
        "if (!im.complete || !im.naturalWidth) return null;"
        "const c = document.createElement('canvas');"
        "c.width = im.naturalWidth; c.height = im.naturalHeight;"
        "const g = c.getContext('2d'); g.imageSmoothingEnabled = false; g.drawImage(im, 0, 0);"
        "return [c.width, c.height, Array.from(g.getImageData(0, 0, c.width, c.height).data)];",
        id_)
    if not rgba:
        fail(f"#{id_} shows no picture")
    w, h, px = rgba
    return w, h, bytes(v for i, v in enumerate(px) if i % 4 != 3)


def close_enough(got, want, tol, what):
    bad = [i for i, (g, w) in enumerate(zip(got, want)) if abs(g - w) > tol]
    if len(got) != len(want) or bad:
        fail(f"{what}: {len(bad)} of {len(want)} bytes differ by more than {tol} "
             f"(first at {bad[:1]}: {[got[i] for i in bad[:3]]} vs {[want[i] for i in bad[:3]]})")


def failed_requests(perf_log):
    bad = []
    for e in perf_log:
        m = json.loads(e["message"])["message"]
        if m["method"] == "Network.responseReceived" and m["params"]["response"]["status"] >= 400:
            bad.append((m["params"]["response"]["status"], m["params"]["response"]["url"]))
        elif m["method"] == "Network.loadingFailed" and not m["params"].get("canceled"):
            bad.append(("failed", m["params"].get("errorText")))
    return bad


def new_driver():
    o = webdriver.ChromeOptions()
    for a in ["--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1000"]:
        o.add_argument(a)
    o.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    if os.path.exists("/usr/bin/chromium"):
        o.binary_location = "/usr/bin/chromium"
    try:
        return webdriver.Chrome(options=o)
    except Exception as e:
        fail(f"cannot start headless Chromium ({e}); scripts/deps installs chromium and "
             "chromium-driver")


def shot(name):
    driver.save_screenshot(os.path.join(SHOTS, name + ".png"))


def click_when(css, what, timeout=10):
    """Finds and clicks, again if the page redrew the element between the two."""
    def go():
        driver.find_element(By.CSS_SELECTOR, css).click()
        return True
    wait(go, timeout, what)


def tab_to(id_, limit=250):
    """Presses Tab until the element with id_ has the focus (keyboard only)."""
    for _ in range(limit):
        if driver.execute_script("return document.activeElement && document.activeElement.id") == id_:
            return
        ActionChains(driver).send_keys(Keys.TAB).perform()
    fail(f"#{id_} is not reachable with the Tab key")


def main():
    global driver
    os.makedirs(SHOTS, exist_ok=True)
    for f in os.listdir(SHOTS):  # a pass leaves this run's pictures only
        if f.endswith(".png"):
            os.remove(os.path.join(SHOTS, f))
    open(LOG, "w").close()
    conf = os.path.join(T, "btfd.conf")
    write_conf(conf)
    p, port = start_btfd(conf)
    api = Api(port)
    url = f"http://127.0.0.1:{port}/"

    # btfd builds the tiny defaults on first use; a scan first, so the page's
    # later scans do not wait for that
    st, r, _ = api.call("POST", "/api/v1/scans", {"sample": "warm-up"})
    if st != 202:
        fail(f"warm-up submit: {st} {r}")
    warm = r["id"]
    wait(lambda: api.scan(warm)["state"] == "completed", 120, "the warm-up scan")

    driver = new_driver()
    # 1. the page loads clean
    t0 = time.time()
    driver.get(url)
    wait(lambda: text("conn") == "connected", 10, "the page to connect")
    wait(lambda: "preset" in text("rig-list"), 10, "the rig panel")
    wait(lambda: driver.find_elements(By.CSS_SELECTOR, "#history-table tbody tr"), 10,
         "the history list")
    time.sleep(2)  # a poll or two more
    severe = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    if severe:
        fail(f"console errors on load: {severe}")
    bad = failed_requests(driver.get_log("performance"))
    if bad:
        fail(f"failed requests on load: {bad}")
    weight = driver.execute_script(
        "const n = performance.getEntriesByType('navigation')[0];"
        "return n.encodedBodySize + performance.getEntriesByType('resource')"
        ".filter(r => !r.name.includes('/api/') && !r.name.endsWith('/health'))"
        ".reduce((s, r) => s + r.encodedBodySize, 0);")
    if not weight or weight >= 300 * 1024:
        fail(f"page weight {weight} bytes (limit 300 kB)")
    # the page's first paint, not the browser's cold start: the median of
    # three loads after this first one (a CI machine runs other tests beside)
    fcps = []
    for _ in range(3):
        driver.get(url)
        wait(lambda: text("conn") == "connected", 10, "the page to connect again")

        def fcp_entry():
            return driver.execute_script(
                "const p = performance.getEntriesByName('first-contentful-paint')[0];"
                "return p ? p.startTime : null;")
        # the browser queues the paint entry after the frame: the page can
        # say "connected" before it is readable, so give it a moment
        t0 = time.time()
        v = fcp_entry()
        while v is None and time.time() - t0 < 5:
            time.sleep(0.05)
            v = fcp_entry()
        fcps.append(v)
    if None in fcps:
        fail(f"no first contentful paint reported: {fcps}")
    fcp = sorted(fcps)[1]
    if fcp >= 1000:
        fail(f"first contentful paint {fcps} ms, median {fcp} (limit 1000)")
    ok(f"page loads with no console error or failed request: {weight} bytes, first paint "
       f"{fcp:.0f} ms (median of {', '.join(f'{x:.0f}' for x in fcps)}), history shows {warm}")
    per = api.get("/api/v1/rig")["health"]["cameras"]
    for c in per:
        want = f"camera {c['camera']}\n{c['frames']} frames, {c['missing_packets']} missing packets"
        wait(lambda: want in text("rig-list"), 5, f"the rig panel's row of camera {c['camera']}")
    ok(f"the rig panel shows each of the {len(per)} cameras' counters as /api/v1/rig has them")
    classes = api.get("/api/v1/classes")
    offered = [o.get_attribute("value") for o in
               driver.find_elements(By.CSS_SELECTOR, "#f-class option")]
    want = ["", "auto"] + [c["name"] for c in classes["classes"]]
    if offered != want or not {"leather", "fabric", "metal"} <= set(offered):
        fail(f"the class picker offers {offered}, /api/v1/classes {want}")
    ok(f"the submit form offers the classes /api/v1/classes lists: {offered[1:]}")
    shot("console-idle")

    # 2. a bad n_s: the API's own message, at the field
    st, ref, _ = api.call("POST", "/api/v1/scans", {"sample": "bad-ns", "n_s": 600})
    if st != 400:
        fail(f"the API took n_s 600 on tiny: {st}")
    driver.find_element(By.ID, "f-sample").send_keys("bad-ns")
    driver.find_element(By.ID, "f-n_s").send_keys("600")
    driver.find_element(By.ID, "submit-btn").click()
    wait(lambda: text("err-n_s") == ref["error"]["message"], 5, "the n_s message at its field")
    if driver.find_element(By.ID, "f-n_s").get_attribute("aria-invalid") != "true":
        fail("the n_s field is not marked invalid")
    shot("console-bad-ns")
    st, ref2, _ = api.call("POST", "/api/v1/scans", {"sample": "bad-code", "code": "arc:0"})
    driver.find_element(By.ID, "f-n_s").clear()
    driver.find_element(By.ID, "f-code").send_keys("arc:0")
    driver.find_element(By.ID, "submit-btn").click()
    wait(lambda: st == 400 and text("err-code") == ref2["error"]["message"], 5,
         "the code's message at its field")
    if text("err-n_s"):
        fail("the n_s message stayed after another submit")
    driver.find_element(By.ID, "f-code").clear()
    ok(f"a bad n_s, and a bad code, show the API's message at their field: {text('err-code')!r}")
    driver.find_element(By.ID, "f-sample").clear()

    # 3. a scan through the form, followed to completed
    driver.find_element(By.ID, "f-sample").send_keys("form-scan")
    driver.find_element(By.ID, "submit-btn").click()
    sid = wait(lambda: driver.find_element(By.ID, "submit-btn").get_attribute("data-last"), 5,
               "the submit to answer")
    if api.scan(sid)["sample"] != "form-scan":
        fail(f"{sid} is not the form's scan")
    wait(lambda: text("run-id") == sid, 15, f"the running panel to show {sid}")
    seen_prog, seen_pts = set(), set()

    def progressing():
        seen_prog.add(float(driver.find_element(By.ID, "run-progress").get_attribute("value")))
        seen_pts.add(int(driver.find_element(By.ID, "errplot").get_attribute("data-points") or 0))
        if max(seen_pts) >= 3 and not os.path.exists(os.path.join(SHOTS, "console-running.png")):
            shot("console-running")
        return text("run-state") == "completed"
    wait(progressing, 60, f"{sid} to complete on the page")
    if api.scan(sid)["state"] != "completed":
        fail(f"the page says completed, the API {api.scan(sid)['state']}")
    if len(seen_prog) < 3 or max(seen_pts) < 2 or len(seen_pts) < 2:
        fail(f"progress {sorted(seen_prog)} / plot points {sorted(seen_pts)} did not move")
    ok(f"{sid} submitted through the form and followed to completed: progress took "
       f"{len(seen_prog)} values, the error plot {sorted(seen_pts)[-1]} points")
    # the page follows the preview by its ETag: unchanged pictures come back
    # 304 (nothing else the page asks for is conditional)
    m = re.search(r'btfd_http_requests_total\{class="3xx"\} (\d+)', api.get("/metrics").decode())
    if not m or int(m.group(1)) < 1:
        fail("the page never asked for the preview conditionally (no 304 in /metrics)")
    ok(f"the preview is polled by its ETag: {m.group(1)} answers 304")
    shot("console-completed")

    # 4. pause, resume; abort with its confirmation
    wait(lambda: driver.find_element(By.ID, "preview").get_attribute("data-scan") == sid, 10,
         f"the preview of {sid}")
    st, r, _ = api.call("POST", "/api/v1/scans", {"sample": "steer"})
    sid2 = r["id"]
    wait(lambda: text("run-id") == sid2 and text("run-state") == "running", 20, f"{sid2} running")
    # the finished scan's picture must not stand for the new one
    shown_for = driver.find_element(By.ID, "preview").get_attribute("data-scan")
    if shown_for == sid:
        fail(f"{sid2} runs but the preview still shows {sid}'s picture")
    ok(f"the preview showed {sid}'s picture, and not once {sid2} ran")
    driver.find_element(By.ID, "btn-pause").click()
    wait(lambda: api.scan(sid2)["state"] == "paused", 20, "the API to say paused")
    wait(lambda: text("run-state") == "paused", 10, "the page to say paused")
    shot("console-paused")
    driver.find_element(By.ID, "btn-resume").click()
    wait(lambda: api.scan(sid2)["state"] == "running", 10, "the API to say running again")
    wait(lambda: text("run-state") == "running", 10, "the page to say running again")
    ok(f"pause and resume of {sid2}")
    driver.find_element(By.ID, "btn-abort").click()
    wait(lambda: driver.find_element(By.ID, "confirm-dialog").get_attribute("open") is not None, 5,
         "the abort confirmation")
    driver.find_element(By.ID, "confirm-no").click()
    time.sleep(0.5)
    if api.scan(sid2)["state"] not in ("running", "completed"):
        fail("cancelling the confirmation aborted the scan")
    driver.find_element(By.ID, "btn-abort").click()
    wait(lambda: driver.find_element(By.ID, "confirm-dialog").get_attribute("open") is not None, 5,
         "the abort confirmation")
    driver.find_element(By.ID, "confirm-yes").click()
    wait(lambda: api.scan(sid2)["state"] == "aborted", 20, "the API to say aborted")
    wait(lambda: text("run-state") == "aborted", 10, "the page to say aborted")
    ok(f"abort of {sid2} asks first (cancel keeps it running), then aborts")

    # 5. queue reorder, clear; a batch
    st, r, _ = api.call("POST", "/api/v1/scans", {"sample": "holder", "n_s": 48})
    holder = r["id"]
    wait(lambda: api.get("/api/v1/queue")["running"] == holder, 20, "the holder to run")
    q = [api.call("POST", "/api/v1/scans", {"sample": f"q{i}"})[1]["id"] for i in range(3)]
    wait(lambda: len(driver.find_elements(By.CSS_SELECTOR, "#queue-list li")) == 3, 10,
         "three queued scans on the page")
    click_when(f"#queue-list li[data-id='{q[0]}'] button[aria-label='move {q[0]} down']",
               f"the down button of {q[0]}")
    wait(lambda: api.get("/api/v1/queue")["order"] == [q[1], q[0], q[2]], 10,
         "the API's order to change")
    wait(lambda: [li.get_attribute("data-id") for li in
                  driver.find_elements(By.CSS_SELECTOR, "#queue-list li")] == [q[1], q[0], q[2]],
         10, "the page's order to change")
    ok(f"queue reorder: {q} -> {[q[1], q[0], q[2]]}")
    shot("console-queue")
    driver.find_element(By.ID, "b-samples").send_keys("batch-a\nbatch-b")
    driver.find_element(By.ID, "batch-btn").click()

    def batch_made():
        bs = api.get("/api/v1/batches")["batches"]
        return bs[0] if bs else None
    b = wait(batch_made, 10, "the batch in the API")
    full = api.get(f"/api/v1/batches/{b['id']}")
    samples = sorted(api.scan(s)["sample"] for s in full["scans"])
    if samples != ["batch-a", "batch-b"] or b["missed"] != "run":
        fail(f"batch {b}: samples {samples}")
    wait(lambda: driver.find_elements(By.CSS_SELECTOR, f"#batch-table tr[data-id='{b['id']}']"),
         10, "the batch on the page")
    ok(f"batch {b['id']} created through the form: {samples}, start {b['start_at']}")
    driver.find_element(By.ID, "queue-clear").click()
    wait(lambda: driver.find_element(By.ID, "confirm-dialog").get_attribute("open") is not None, 5,
         "the clear confirmation")
    driver.find_element(By.ID, "confirm-yes").click()
    wait(lambda: api.get("/api/v1/queue")["order"] == [], 10, "the queue to be cleared")
    ok("the queue is cleared after its confirmation")
    abort(api, holder)
    wait(lambda: api.scan(holder)["state"] == "aborted", 20, "the holder to abort")

    # 6. the result viewer, against the judge
    driver.execute_script("window.scrollTo(0, 0)")
    click_when(f"#history-table tr[data-id='{sid}']", f"{sid} in the history")
    wait(lambda: not driver.find_element(By.ID, "detail").get_attribute("hidden") and
         driver.find_element(By.ID, "v-error").get_attribute("src"), 15, "the viewer's pictures")
    result = os.path.join(T, "state", "scans", sid, "result.exr")
    view = api.get(f"/api/v1/scans/{sid}/view")
    w, h = view["rig"]["width"], view["rig"]["height"]

    def judge_row(led, cam=0, rot=0):
        out = subprocess.run([TRUTH, "row", result, "tiny", "leather", "1", str(rot), str(cam),
                              str(led)], capture_output=True, text=True)
        if out.returncode:
            fail(f"the judge: {out.stderr}")
        return json.loads(out.stdout)

    def check_pictures(led):
        j = judge_row(led)
        exposure = 1 / (4 * median(j["result"]))
        for id_, want in (("v-result", tonemap(j["result"], exposure)),
                          ("v-truth", tonemap(j["truth"], exposure))):
            pw, ph, px = img_pixels(id_)
            if (pw, ph) != (w, h):
                fail(f"#{id_} is {pw}x{ph}, not {w}x{h}")
            close_enough(px, want, 1, f"#{id_} for LED {led}")
        st, png, hdr = api.call("GET", f"/api/v1/scans/{sid}/render?led={led}&cam=0&rot=0")
        if st != 200 or abs(float(hdr["X-Btf-Exposure"]) / exposure - 1) > 1e-6:
            fail(f"render: {st}, exposure {hdr.get('X-Btf-Exposure')} against {exposure}")
        if png_pixels(png)[2] != img_pixels("v-result")[2]:
            fail("the page does not show the PNG btfd sends")
        eps = 1e-3 * median(j["truth"])
        want = []
        for p in range(w * h):
            rel = sum(abs(j["result"][3 * p + k] - j["truth"][3 * p + k]) /
                      max(j["truth"][3 * p + k], eps) for k in range(3)) / 3
            want += heat(rel)
        close_enough(img_pixels("v-error")[2], want, 2, f"the error map for LED {led}")
        return img_pixels("v-result")[2]

    px0 = check_pictures(0)
    if len(set(px0)) < 8:
        fail("the result picture is blank")
    led = 13
    click_when(f"#dome circle[data-led='{led}']", f"LED {led} on the dome")
    wait(lambda: driver.find_element(By.ID, "v-result").get_attribute("data-led") == str(led), 10,
         "the pictures of the clicked LED")
    px1 = check_pictures(led)
    if px1 == px0:
        fail("the picture did not change with the LED")
    ok(f"the viewer's result, truth and error pictures ({w}x{h}) match the judge's own "
       f"expansion and rendering for LEDs 0 and {led}, and change with the LED")
    driver.find_element(By.ID, "v-ev").send_keys(Keys.ARROW_RIGHT)  # +0.5 EV
    wait(lambda: text("v-ev-text") == "+0.5 EV", 5, "the exposure slider")
    jr = judge_row(led)
    want = tonemap(jr["result"], 2 ** 0.5 / (4 * median(jr["result"])))
    wait(lambda: img_pixels("v-result")[2] != px1, 10, "a brighter picture")
    close_enough(img_pixels("v-result")[2], want, 1, "the picture at +0.5 EV")
    ok("the exposure slider draws the picture 2^0.5 brighter")
    judge = subprocess.run([TRUTH, "truth", result, "tiny", "leather", "1", "10"],
                           capture_output=True, text=True).stdout
    m = re.search(r"leather:1: mean relative error ([\d.]+), log-RMSE ([\d.]+)", judge)
    wait(lambda: "log-RMSE" in text("d-score"), 15, "the score")
    shown = re.search(r"log-RMSE ([\d.]+), mean relative ([\d.]+)", text("d-score"))
    if not m or not shown or abs(float(shown.group(1)) - float(m.group(2))) > 6e-4 or \
            abs(float(shown.group(2)) - float(m.group(1))) > 6e-4 * max(1, float(m.group(1))):
        fail(f"score {text('d-score')!r} against the judge's {judge!r}")
    ev = driver.find_elements(By.CSS_SELECTOR, "#d-events li")
    if not any(" quality " in e.text for e in ev) or "verdict" not in text("d-quality"):
        fail("the scan detail lacks its quality flags or events")
    ok(f"scan detail: score {text('d-score')!r} equals the judge's; {len(ev)} events and the "
       "quality flags are listed")
    dl = os.path.join(T, "downloads")
    os.makedirs(dl)
    driver.execute_cdp_cmd("Browser.setDownloadBehavior", {"behavior": "allow", "downloadPath": dl})
    driver.find_element(By.ID, "d-download").click()
    got = os.path.join(dl, f"form-scan-{sid}.exr")
    wait(lambda: os.path.exists(got) and os.path.getsize(got) == os.path.getsize(result), 15,
         "the downloaded result")
    with open(got, "rb") as a, open(result, "rb") as b:
        if a.read() != b.read():
            fail("the downloaded result is not btfd's result.exr")
    ok(f"the result downloads through the page: {os.path.getsize(got)} bytes, btfd's own file")
    shot("console-viewer")

    # 6b. history: ten a page, Older and Newer, the state and sample filters
    st, r, _ = api.call("POST", "/api/v1/scans", {"sample": "holder-2", "n_s": 48})
    holder = r["id"]
    wait(lambda: api.get("/api/v1/queue")["running"] == holder, 20, "the second holder to run")
    for i in range(11):
        hid = api.call("POST", "/api/v1/scans", {"sample": f"hist-{i}"})[1]["id"]
        abort(api, hid)
    abort(api, holder)
    # it may have finished first on a loaded machine: either way it is done
    wait(lambda: api.scan(holder)["state"] in ("aborted", "completed"), 20,
         "the second holder to end")
    wait(lambda: api.get("/api/v1/queue")["running"] is None, 20, "the rig to be free")

    def rows():
        return [tr.get_attribute("data-id") for tr in
                driver.find_elements(By.CSS_SELECTOR, "#history-table tbody tr")]

    def ids(q):
        return [s["id"] for s in api.get("/api/v1/scans?" + q)["scans"]]
    first = ids("limit=10")
    wait(lambda: rows() == first, 12, "the history's first page (the page refreshes it every 5 s)")
    driver.find_element(By.ID, "h-older").click()
    second = ids(f"limit=10&before={first[-1]}")
    wait(lambda: rows() == second, 10, "the history's second page")
    driver.find_element(By.ID, "h-newer").click()
    wait(lambda: rows() == first, 10, "the first page again")
    Select(driver.find_element(By.ID, "h-state")).select_by_visible_text("completed")
    done = ids("state=completed&limit=10")
    wait(lambda: rows() == done, 10, "the completed scans")
    Select(driver.find_element(By.ID, "h-state")).select_by_visible_text("aborted")
    aborted = ids("state=aborted&limit=10")
    wait(lambda: rows() == aborted, 10, "the aborted scans")
    driver.find_element(By.ID, "h-sample").send_keys("hist-1")
    want = [s["id"] for s in api.get("/api/v1/scans?state=aborted&limit=10")["scans"]
            if "hist-1" in s["sample"]]
    wait(lambda: rows() == want, 10, "the sample filter")
    driver.find_element(By.ID, "h-sample").clear()
    Select(driver.find_element(By.ID, "h-state")).select_by_visible_text("all")
    ok(f"history: pages {first[0]}..{first[-1]} and {second[0]}..{second[-1]} as the API's "
       f"cursor gives them; state filters ({len(done)} completed, {len(aborted)} aborted) and "
       f"the sample filter ({len(want)} rows)")

    # 7. keyboard only: submit, pause, resume, abort
    driver.get(url)
    wait(lambda: text("conn") == "connected", 10, "the page again")
    driver.find_element(By.TAG_NAME, "body").click()
    tab_to("f-sample")
    ActionChains(driver).send_keys("keys-only", Keys.ENTER).perform()
    kid = wait(lambda: driver.find_element(By.ID, "submit-btn").get_attribute("data-last"), 5,
               "the keyboard submit")
    wait(lambda: text("run-id") == kid and text("run-state") == "running", 20, f"{kid} running")
    tab_to("btn-pause")
    ActionChains(driver).send_keys(Keys.SPACE).perform()
    wait(lambda: api.scan(kid)["state"] == "paused", 20, "a keyboard pause")
    wait(lambda: driver.find_element(By.ID, "btn-resume").is_enabled(), 10, "resume enabled")
    tab_to("btn-resume")
    ActionChains(driver).send_keys(Keys.ENTER).perform()
    wait(lambda: api.scan(kid)["state"] == "running", 10, "a keyboard resume")
    tab_to("btn-abort")
    ActionChains(driver).send_keys(Keys.ENTER).perform()
    wait(lambda: driver.execute_script("return document.activeElement.id") == "confirm-no", 5,
         "the focus on the confirmation's Cancel")
    ActionChains(driver).send_keys(Keys.TAB, Keys.ENTER).perform()
    wait(lambda: api.scan(kid)["state"] == "aborted", 20, "a keyboard abort")
    ok(f"keyboard only: {kid} submitted, paused, resumed and aborted with Tab, Enter and Space")
    stop(p)

    # 8. tokens: the prompt, a refused token, the right one
    write_conf(conf, tokens=True)
    p, port = start_btfd(conf, port)
    api = Api(port, TOKEN)
    driver.quit()
    driver = new_driver()
    driver.get(url)
    wait(lambda: driver.find_element(By.ID, "token-dialog").get_attribute("open") is not None, 10,
         "the token prompt")
    shot("console-token")
    driver.find_element(By.ID, "token-input").send_keys("wrong-token-wrong-token", Keys.ENTER)
    wait(lambda: driver.find_element(By.ID, "token-dialog").get_attribute("open") is not None and
         "refused" in text("token-err"), 10, "the prompt again after a wrong token")
    driver.find_element(By.ID, "token-input").send_keys(TOKEN, Keys.ENTER)
    wait(lambda: "preset" in text("rig-list"), 10, "the rig panel with the token")
    if driver.execute_script("return sessionStorage.getItem('btfd-token')") != TOKEN:
        fail("the token is not kept for the tab's session")
    ok("tokens: the page asks, a wrong token asks again, the right one is kept for the session")

    # 9. a btfd restart mid-scan
    st, r, _ = api.call("POST", "/api/v1/scans", {"sample": "restart"})
    rid = r["id"]
    wait(lambda: text("run-id") == rid and api.scan(rid)["steps_done"] >= 3, 30,
         f"{rid} a few steps in")
    pts_before = int(driver.find_element(By.ID, "errplot").get_attribute("data-points") or 0)
    p.send_signal(signal.SIGKILL)
    p.wait()
    wait(lambda: "unreachable" in text("conn"), 10, "the page to notice btfd is gone")
    shot("console-disconnected")
    p, _ = start_btfd(conf, port)
    wait(lambda: text("conn") == "connected", 15, "the page to reconnect")
    wait(lambda: api.scan(rid)["state"] == "completed", 60, f"{rid} to resume and complete")
    wait(lambda: text("run-id") == rid and text("run-state") == "completed", 20,
         "the page to follow the resumed scan to its end")
    s = api.scan(rid)
    pts = int(driver.find_element(By.ID, "errplot").get_attribute("data-points") or 0)
    if s["resumes"] < 1 or pts <= pts_before:
        fail(f"resumes {s['resumes']}, plot points {pts_before} -> {pts}")
    ok(f"btfd killed mid-scan and restarted: the page reconnected and followed {rid} "
       f"(resumed {s['resumes']}x) to completed; plot points {pts_before} -> {pts}")
    warns = api.get(f"/api/v1/scans/{rid}/view")["meta"]["quality"]["warnings"]
    if not warns:
        fail(f"{rid} with a dark camera has no warning")
    shown = [li.text for li in driver.find_elements(By.CSS_SELECTOR, "#warnings li.warn")]
    if warns[0] not in shown:
        fail(f"the warning {warns[0]!r} is not among the page's {shown}")
    ok(f"the scan's warning shows as it arrives: {warns[0][:70]!r}...")

    # 10. the alarm: the dome (btf-emu) stops answering, so the LEDs-off
    # after the failed scan is never confirmed
    if not EMU:
        print("console: the alarm case needs btf-emu (a build with the Modbus backend): "
              "not run")
    else:
        stop(p)
        port_file = os.path.join(T, "emu.port")
        elog = open(LOG, "a")
        emu = subprocess.Popen([EMU, "--tcp", "127.0.0.1:0", "--port-file", port_file,
                                "--leds", "24", "--rig", "tiny", "--time-scale", "0.02",
                                "--log", os.path.join(T, "emu.log")], stdout=elog, stderr=elog)
        procs.append(emu)
        eport = wait(lambda: open(port_file).read().strip() if os.path.exists(port_file) else None,
                     10, "btf-emu's port")
        write_conf(conf, tokens=True, rig=f"light = modbus\nmodbus.uri = tcp://127.0.0.1:{eport}\n"
                                          "modbus.timeout_ms = 200\n")
        p, _ = start_btfd(conf, port)
        wait(lambda: text("conn") == "connected", 15, "the page to reconnect")
        st, r, _ = api.call("POST", "/api/v1/scans", {"sample": "dark-dome"})
        aid = r["id"]
        wait(lambda: api.scan(aid)["steps_done"] >= 1, 60, f"{aid} a step in on the Modbus dome")
        emu.send_signal(signal.SIGSTOP)

        def alarm_api():
            a = api.get("/health")["alarms"]
            return a[0] if a else None
        why = wait(alarm_api, 60, "the API's 'dome may be lit' alarm")
        wait(lambda: driver.find_element(By.ID, "alarm").is_displayed() and
             text("alarm").startswith("dome may be lit"), 10, "the page's alarm bar")
        if not why.startswith("dome may be lit"):
            fail(f"the alarm reads {why!r}")
        shot("console-alarm")
        emu.send_signal(signal.SIGCONT)
        wait(lambda: alarm_api() is None, 60, "the alarm to clear once the dome answers")
        wait(lambda: not driver.find_element(By.ID, "alarm").is_displayed(), 10,
             "the page's alarm bar to go")
        ok(f"the alarm shows while the dome does not confirm its off ({why[:60]!r}...), "
           "and goes once it does")
    shot("console-resumed")
    print(f"console: {checks} checks, 0 failed")


if __name__ == "__main__":
    try:
        main()
    finally:
        cleanup()

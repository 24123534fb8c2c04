"""The other side of the daemon's LSL tests (tests/lsl.rs), in pylsl.

outlet   streams EMG frames from a raw little-endian float32 file ([frames, channels], or noise
         without --data) at the
         nominal rate, in 10 ms chunks: sample i is stamped start + i / rate (start on this
         machine's LSL clock, written to --start-out), each chunk pushed once its last sample is
         due (stamped with the push time: the push -> read latency is measurable). With
         --pause-at/--pause-for the outlet is destroyed and re-created with the same source id
         (the samples of the pause are lost, as from an amplifier whose app restarted).
inlet    resolves a stream by name and writes "timestamp received values..." lines (after a
         first line with its type, nominal rate and channel labels / units).
shapes   offers streams of the wrong shape (16 channels; 8 channels at 1000 Hz; int16).
hostile  pushes samples with NaN, timestamps going backwards and a forward gap.
drift    declares 2000 Hz but sends (and stamps) --actual-rate samples/s.
restart  an outlet without a source id that goes away for 2 s and comes back.
"""

import argparse
import sys
import time

import numpy as np
import pylsl


def outlet_info(name, channels, rate, fmt=pylsl.cf_float32, source_id=None):
    info = pylsl.StreamInfo(name, "EMG", channels, rate, fmt, f"{name}-id" if source_id is None else source_id)
    chans = info.desc().append_child("channels")
    for c in range(channels):
        ch = chans.append_child("channel")
        ch.append_child_value("label", f"e{c}")
        ch.append_child_value("unit", "millivolts")
        ch.append_child_value("type", "EMG")
    return info


def outlet(a):
    if a.data:
        data = np.fromfile(a.data, dtype="<f4").reshape(-1, a.channels)
    else:  # 10 s of noise at EMG amplitudes (for latency runs, where the gesture does not matter)
        data = np.random.default_rng(0).normal(0.0, 0.05, (20000, a.channels)).astype(np.float32)
    rate = a.rate
    out = pylsl.StreamOutlet(outlet_info(a.name, a.channels, rate, source_id=a.source_id))
    start = pylsl.local_clock() + 0.5
    with open(a.start_out, "w") as f:
        f.write(f"{start!r}\n")
    sent = 0
    paused = False
    end = start + a.duration
    while True:
        now = pylsl.local_clock()
        if now >= end:
            break
        if a.pause_at is not None and not paused and now >= start + a.pause_at:
            del out
            paused = True
            time.sleep(a.pause_for)
            out = pylsl.StreamOutlet(outlet_info(a.name, a.channels, rate, source_id=a.source_id))
            # The amplifier kept sampling: what was not sent during the pause is lost.
            sent = int((pylsl.local_clock() - start) * rate)
            continue
        due = int((now - start) * rate)
        if due - sent >= 20:
            idx = np.arange(sent, due) % len(data)
            out.push_chunk(data[idx], pylsl.local_clock())
            sent = due
        time.sleep(0.002)


def inlet(a):
    streams = pylsl.resolve_byprop("name", a.name, 1, a.resolve_timeout)
    if not streams:
        print(f"no stream {a.name!r}", file=sys.stderr)
        sys.exit(2)
    inl = pylsl.StreamInlet(streams[0], max_buflen=60)
    inl.open_stream(10)
    info = inl.info(10)
    labels = []
    ch = info.desc().child("channels").child("channel")
    while not ch.empty():
        labels.append(ch.child_value("label") + "/" + ch.child_value("unit"))
        ch = ch.next_sibling()
    with open(a.out, "w") as f:
        # The first line: the stream's type, nominal rate and channel labels / units.
        f.write(" ".join(["ready", info.type(), repr(info.nominal_srate())] + labels) + "\n")
        f.flush()
        end = time.time() + a.duration
        while time.time() < end:
            chunk, stamps = inl.pull_chunk(timeout=0.2)
            got = pylsl.local_clock()
            for v, t in zip(chunk, stamps):
                f.write(" ".join([repr(t), repr(got)] + [repr(x) for x in v]) + "\n")
            f.flush()


def shapes(a):
    outs = [
        pylsl.StreamOutlet(outlet_info(a.name + "-16ch", 16, 2000.0)),
        pylsl.StreamOutlet(outlet_info(a.name + "-1khz", 8, 1000.0)),
        pylsl.StreamOutlet(outlet_info(a.name + "-int16", 8, 2000.0, pylsl.cf_int16)),
    ]
    time.sleep(a.duration)
    del outs


def hostile(a):
    out = pylsl.StreamOutlet(outlet_info(a.name, 8, 2000.0))
    # Wait for the reader before pushing (samples pushed before it connects are not kept).
    if not out.wait_for_consumers(30):
        sys.exit(3)
    time.sleep(0.5)
    t = pylsl.local_clock()
    i = 0

    def push(n, nan=False):
        nonlocal i
        x = np.full((n, 8), 0.1, dtype=np.float32)
        if nan:
            x[n // 2, 3] = np.nan
        for k in range(n):
            out.push_sample(x[k].tolist(), t + (i + k) / 2000.0)
        i += n

    push(200)                   # 0..200 on time
    push(200, nan=True)         # a NaN sample
    i += 1000                   # 0.5 s missing: a forward gap of 1000 frames
    push(200)
    t -= 2.0                    # the clock goes back 2 s
    push(200)
    out.push_sample([0.1] * 8, float("nan"))  # a non-finite timestamp
    i += 1
    push(199)
    time.sleep(a.duration)


def drift(a):
    # Declares 2000 Hz, sends (and stamps) a.actual_rate: an amplifier whose clock is off.
    out = pylsl.StreamOutlet(outlet_info(a.name, 8, 2000.0))
    if not out.wait_for_consumers(30):
        sys.exit(3)
    start = pylsl.local_clock()
    sent = 0
    rng = np.random.default_rng(1)
    while pylsl.local_clock() < start + a.duration:
        due = int((pylsl.local_clock() - start) * a.actual_rate)
        if due - sent >= 20:
            n = due - sent
            out.push_chunk(rng.normal(0.0, 0.05, (n, 8)).astype(np.float32), [start + (sent + k) / a.actual_rate for k in range(n)])
            sent = due
        time.sleep(0.002)


def restart(a):
    # An outlet without a source id (liblsl cannot recover it by itself): 3 s of noise, gone
    # for 2 s, then back under the same name.
    rng = np.random.default_rng(2)
    for life in range(2):
        out = pylsl.StreamOutlet(outlet_info(a.name, 8, 2000.0, source_id=""))
        start = pylsl.local_clock()
        sent = 0
        while pylsl.local_clock() < start + (3.0 if life == 0 else a.duration):
            due = int((pylsl.local_clock() - start) * 2000.0)
            if due - sent >= 20:
                out.push_chunk(rng.normal(0.0, 0.05, (due - sent, 8)).astype(np.float32), pylsl.local_clock())
                sent = due
            time.sleep(0.002)
        del out
        time.sleep(2.0)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mode", choices=["outlet", "inlet", "shapes", "hostile", "drift", "restart"])
    p.add_argument("--actual-rate", type=float, default=2030.0)
    p.add_argument("--name", required=True)
    p.add_argument("--data")
    p.add_argument("--source-id", help="outlet: the source id (default NAME-id)")
    p.add_argument("--channels", type=int, default=8)
    p.add_argument("--rate", type=float, default=2000.0)
    p.add_argument("--duration", type=float, default=30.0)
    p.add_argument("--start-out")
    p.add_argument("--pause-at", type=float)
    p.add_argument("--pause-for", type=float, default=3.0)
    p.add_argument("--out")
    p.add_argument("--resolve-timeout", type=float, default=30.0)
    a = p.parse_args()
    {"outlet": outlet, "inlet": inlet, "shapes": shapes, "hostile": hostile, "drift": drift, "restart": restart}[a.mode](a)


if __name__ == "__main__":
    main()

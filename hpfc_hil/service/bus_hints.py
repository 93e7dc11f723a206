"""What to do when a bus cannot be opened or answers nothing: one sentence per case, for
the messages of ``hpfc daemon``, ``hpfc sim`` and ``hpfc bus`` (no traceback, the cause and
the next step).

The recipes here are the ones the README's quick start and ``tools/netns_session.sh`` use.
"""

from __future__ import annotations

from drivers.bus_open import NETNS_SETUP


def open_failure(interface: str, channel: str, exc: BaseException | str) -> str:
    """Why the bus ``interface``/``channel`` did not open, and how to get one."""
    text = f"cannot open the bus ({interface} {channel}): {exc}"
    if interface == "udp_multicast":
        return (
            f"{text}. udp_multicast runs inside a private network namespace whose lo has multicast "
            f"on and a route for 224.0.0.0/4, every process of the bus in that same namespace: "
            f"`sudo unshare -n sh -c '{NETNS_SETUP} && exec hpfc ...'`, or tools/netns_session.sh"
        )
    if interface == "socketcan":
        return (
            f"{text}. Is {channel} up? `ip link show {channel}`; a real adapter: "
            f"`sudo ip link set {channel} up type can bitrate 1000000`; a virtual one where the kernel "
            f"has vcan: `sudo modprobe vcan && sudo ip link add dev {channel} type vcan && "
            f"sudo ip link set {channel} up`"
        )
    return text


def silent_bus(interface: str, channel: str, sim_flag: str = "") -> str:
    """The next step when nothing answers on an open bus; ``sim_flag``: the command's own
    option for an emulator in its process (``--sim``), if it has one."""
    if interface == "virtual":
        own = f"use {sim_flag} for the emulator in this process, or " if sim_flag else ""
        return (
            f"nothing answers on the virtual bus {channel!r}: python-can's virtual bus joins only "
            f"buses of this one process; {own}run `hpfc sim` and this command on udp_multicast in one "
            "network namespace (tools/netns_session.sh -- COMMAND)"
        )
    return (
        f"nothing answers on {interface} {channel}: are the drives powered and wired, is the bitrate "
        "right (bus.yaml bitrate), and are the node ids those of bus.yaml? `hpfc bus scan` lists the "
        "nodes that answer"
    )

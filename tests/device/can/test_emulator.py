"""The CiA 402 / AK MIT drive emulators on python-can's virtual bus, driven by a generic
CANopen master (the `canopen` package's BaseNode402 with the shipped EDS) and by raw
frames."""

from __future__ import annotations

import contextlib
import math
import queue
import struct
import threading
import time
import uuid
from collections.abc import Callable, Iterator

import can
import numpy as np
import pinocchio as pin
import pytest

canopen = pytest.importorskip("canopen")
from canopen.profiles.p402 import BaseNode402  # noqa: E402
from canopen.sdo import SdoAbortedError  # noqa: E402

from device.can import mit  # noqa: E402
from device.can.emulator import (  # noqa: E402
    EDS_PATH,
    MIT_MASTER_ID,
    STEP_TIMEOUT_S,
    EmulatedPlant,
    MotorConfig,
    motor_configs,
    run_emulator,
)
from device.robots import load_robot  # noqa: E402

MASTER_ID = 0x7F


@pytest.fixture
def channel(request: pytest.FixtureRequest) -> str:
    """A virtual channel no other test uses."""
    return f"emu-{request.node.name}-{uuid.uuid4().hex[:8]}"


def wait_until(pred: Callable[[], bool], timeout: float = 2.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.002)
    return pred()


def settle(emu, quiet_s: float = 0.1) -> None:
    """Wait until no frame has reached the emulator for `quiet_s`."""
    last = -1
    while emu.stats.frames_in != last:
        last = emu.stats.frames_in
        time.sleep(quiet_s)


@contextlib.contextmanager
def master(channel: str, *node_ids: int) -> Iterator[tuple[canopen.Network, list]]:
    """A canopen Network with one BaseNode402 per node id (the shipped EDS)."""
    net = canopen.Network()
    net.connect(interface="virtual", channel=channel)
    nodes = []
    for nid in node_ids:
        node = BaseNode402(nid, str(EDS_PATH))
        node.sdo.RESPONSE_TIMEOUT = 1.0  # the default 0.3 s is tight on a loaded 2-core box
        net.add_node(node)
        nodes.append(node)
    try:
        yield net, nodes
    finally:
        net.disconnect()


@contextlib.contextmanager
def raw_bus(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        yield bus
    finally:
        bus.shutdown()


def recv_until(bus: can.BusABC, pred: Callable[[can.Message], bool],
               timeout: float = 1.0) -> can.Message | None:
    end = time.monotonic() + timeout
    while (left := end - time.monotonic()) > 0:
        msg = bus.recv(left)
        if msg is not None and pred(msg):
            return msg
    return None


def send(bus: can.BusABC, cob: int, data: bytes | list[int], **kw) -> None:
    bus.send(can.Message(arbitration_id=cob, data=bytes(data), is_extended_id=False, **kw))


def state_of(node: BaseNode402) -> str:
    """The CiA 402 state from an SDO read of the statusword."""
    sw = node.sdo[0x6041].raw
    for name, (mask, value) in (("NOT READY TO SWITCH ON", (0x4F, 0x00)),
                                ("SWITCH ON DISABLED", (0x4F, 0x40)),
                                ("READY TO SWITCH ON", (0x6F, 0x21)),
                                ("SWITCHED ON", (0x6F, 0x23)),
                                ("OPERATION ENABLED", (0x6F, 0x27)),
                                ("QUICK STOP ACTIVE", (0x6F, 0x07)),
                                ("FAULT REACTION ACTIVE", (0x4F, 0x0F)),
                                ("FAULT", (0x4F, 0x08))):
        if sw & mask == value:
            return name
    return f"UNKNOWN 0x{sw:04X}"


def cw(node: BaseNode402, value: int) -> None:
    node.sdo[0x6040].raw = value


def enable_by_sdo(node: BaseNode402) -> None:
    """Shutdown, switch on, enable operation — the controlword written by SDO."""
    for value in (0x06, 0x07, 0x0F):
        cw(node, value)
    assert state_of(node) == "OPERATION ENABLED"


# ============================================================ (1) generic master
@pytest.mark.timeout(60)
def test_generic_canopen_master_configures_enables_and_drives_a_joint(channel: str) -> None:
    with run_emulator("rehab3d", "cia402", channel) as emu, master(channel, 1) as (net, nodes):
        node = nodes[0]
        node.nmt.state = "PRE-OPERATIONAL"
        # SDO: a string longer than 4 bytes comes by segmented upload; 0x6502 bit 9 = CST
        assert node.sdo[0x1008].raw == "rehab-games emulated CiA 402 drive"
        assert node.sdo[0x6502].raw & (1 << 9)
        cfg = emu.motor_configs[0]
        assert node.sdo[0x6076].raw == cfg.rated_torque_mnm == 60000
        assert node.sdo[0x608F][1].raw == cfg.counts_per_rev

        # PDO configuration by SDO, exactly as canopen's pdo.save() does it
        node.rpdo.read()
        node.tpdo.read()
        rpdo, tpdo1, tpdo2 = node.rpdo[1], node.tpdo[1], node.tpdo[2]
        rpdo.clear()
        rpdo.add_variable(0x6040)
        rpdo.add_variable(0x6071)
        rpdo.trans_type = 1
        rpdo.enabled = True
        tpdo1.clear()
        for index in (0x6041, 0x6064, 0x6077):
            tpdo1.add_variable(index)
        tpdo1.trans_type = 1
        tpdo1.enabled = True
        tpdo2.clear()
        tpdo2.add_variable(0x606C)
        tpdo2.add_variable(0x6061)  # not in the default mapping: proves the remap
        tpdo2.trans_type = 1
        tpdo2.enabled = True
        node.rpdo.save()
        node.tpdo.save()
        assert node.sdo[0x1A01][0].raw == 2
        assert node.sdo[0x1A01][2].raw == 0x60610008
        node.setup_402_state_machine(read_pdos=False)

        node.nmt.state = "OPERATIONAL"
        # Finding: with a synchronous RPDO (type 1) canopen's controlword setter only
        # updates the RPDO's data (`is_periodic`), so without an RPDO transmission and a
        # SYNC the state machine never moves and the setter times out.
        with pytest.raises(RuntimeError):
            node.state = "READY TO SWITCH ON"
        # With the RPDO transmitted periodically and a SYNC producer, BaseNode402's own
        # state walk works: each SYNC applies the controlword and returns the statusword.
        node.TIMEOUT_CHECK_TPDO = 1.0  # canopen's 0.2–0.8 s: tight on a loaded machine
        node.TIMEOUT_SWITCH_STATE_SINGLE = 2.0
        node.TIMEOUT_SWITCH_STATE_FINAL = 5.0
        node.TIMEOUT_SWITCH_OP_MODE = 2.0
        net.sync.start(0.004)
        rpdo.start(0.004)
        # 0x6060 by SDO (it is in no RPDO here), confirmed by 0x6061 in TPDO2
        node.op_mode = "CYCLIC SYNCHRONOUS TORQUE"
        assert node.op_mode == "CYCLIC SYNCHRONOUS TORQUE"
        assert node.tpdo_values[0x6061] == 10
        node.state = "OPERATION ENABLED"
        assert node.state == "OPERATION ENABLED"
        assert node.statusword & 0x10  # voltage enabled
        net.sync.stop()
        rpdo.stop()
        settle(emu)  # frames still queued are served

        # Lockstep by hand: RPDO (enable, torque), SYNC, then the TPDOs of that SYNC.
        got: queue.Queue = queue.Queue()
        tpdo1.add_callback(lambda m: got.put(("t1", m["Position actual value"].raw,
                                              m["Torque actual value"].raw,
                                              m["Statusword"].raw)))
        tpdo2.add_callback(lambda m: got.put(("t2", m["Velocity actual value"].raw)))
        plant = emu.backend
        ref = EmulatedPlant(emu.robot, seed=0, dt_s=emu.dt_s)
        ref.open()
        with emu.paused():
            ref.set_state(plant.q.copy(), plant.v.copy())
            ref.brake_anchor = plant.brake_anchor.copy()
            ref.brake_mask, ref.brake = plant.brake_mask, plant.brake
            ref.brake_holding = plant.brake_holding.copy()
        q0 = plant.q[0]
        per_mille = cfg.per_mille(5.0)  # +5 N·m at joint 1
        tau = np.array([cfg.joint_torque_nm(per_mille), 0.0, 0.0])
        steps = 200
        for _ in range(steps):
            rpdo["Controlword"].raw = 0x0F
            rpdo["Target torque"].raw = per_mille
            rpdo.transmit()
            net.sync.transmit()
            first = got.get(timeout=1.0)
            second = got.get(timeout=1.0)
            ref.write_joints(tau, (False, True, True))
        t1 = first if first[0] == "t1" else second
        t2 = second if first[0] == "t1" else first
        # the emulator's plant is exactly the simulator stepped with those torques
        assert np.allclose(plant.q, ref.q, atol=1e-12, rtol=0)
        assert t1[1] == cfg.counts(ref.q[0])
        assert t1[2] == per_mille
        assert t1[3] & 0x6F == 0x27 and t1[3] & 0x1000  # follows the command value
        assert t2[1] == cfg.counts_per_s(ref.v[0])
        # sign and magnitude: +τ turns joint 1 positive, ≈ ½·(τ − Coulomb)/M₁₁·t²
        dq = plant.q[0] - q0
        m11 = pin.crba(emu.robot.model_arm, emu.robot.model_arm.createData(), plant.q)[0, 0]
        t = steps * emu.dt_s
        expected = 0.5 * (tau[0] - emu.robot.coulomb[0]) / m11 * t * t
        assert dq > 0
        assert dq == pytest.approx(expected, rel=0.15)
        # the braked joints held (the brake is a stiff 15 Hz spring: a little sag)
        assert abs(plant.q[1] - ref.brake_anchor[1]) < 5e-3


# =============================================================== (2) transitions
@pytest.mark.timeout(60)
def test_every_402_transition_quick_stop_fault_and_fault_reset(channel: str) -> None:
    with run_emulator("rehab3d", "cia402", channel) as emu, master(channel, 2) as (net, nodes):
        node = nodes[0]
        assert state_of(node) == "SWITCH ON DISABLED"
        sw = node.sdo[0x6041].raw
        assert sw & 0x10 and sw & 0x200  # voltage enabled, remote
        node.sdo[0x6060].raw = 10
        assert node.sdo[0x6061].raw == 10
        cw(node, 0x06)
        assert state_of(node) == "READY TO SWITCH ON"               # 2
        cw(node, 0x00)
        assert state_of(node) == "SWITCH ON DISABLED"               # 7 (disable voltage)
        cw(node, 0x06)
        cw(node, 0x02)
        assert state_of(node) == "SWITCH ON DISABLED"               # 7 (quick stop)
        cw(node, 0x06)
        cw(node, 0x07)
        assert state_of(node) == "SWITCHED ON"                      # 3
        cw(node, 0x06)
        assert state_of(node) == "READY TO SWITCH ON"               # 6
        cw(node, 0x07)
        cw(node, 0x00)
        assert state_of(node) == "SWITCH ON DISABLED"               # 10
        cw(node, 0x06)
        cw(node, 0x0F)
        assert state_of(node) == "OPERATION ENABLED"                # 3 + 4 at once
        cw(node, 0x07)
        assert state_of(node) == "SWITCHED ON"                      # 5
        cw(node, 0x0F)
        assert state_of(node) == "OPERATION ENABLED"                # 4
        cw(node, 0x06)
        assert state_of(node) == "READY TO SWITCH ON"               # 8
        enable_by_sdo(node)
        cw(node, 0x00)
        assert state_of(node) == "SWITCH ON DISABLED"               # 9

        # torque only in OPERATION ENABLED: SYNC steps, 0x6077 and the brake say so
        node.sdo[0x6071].raw = 50
        enable_by_sdo(node)
        net.sync.transmit()
        assert wait_until(lambda: emu.stats.plant_steps >= 1)
        assert node.sdo[0x6077].raw == 50
        assert emu.backend.brake_mask[1] is False
        assert node.sdo[0x6041].raw & 0x1000
        node.sdo[0x6072].raw = 30                                  # max torque clamps
        net.sync.transmit()
        assert wait_until(lambda: emu.stats.plant_steps >= 2)
        assert node.sdo[0x6077].raw == 30
        assert node.sdo[0x6041].raw & 0x0800                        # internal limit
        node.sdo[0x6072].raw = 1000

        # quick stop, option 6 (default): stay in quick stop active, 0x0F resumes
        assert node.sdo[0x605A].raw == 6
        cw(node, 0x02)
        assert state_of(node) == "QUICK STOP ACTIVE"                # 11
        net.sync.transmit()
        assert wait_until(lambda: emu.stats.plant_steps >= 3)
        assert node.sdo[0x6077].raw == 0 and emu.backend.brake_mask[1] is True
        cw(node, 0x0F)
        assert state_of(node) == "OPERATION ENABLED"                # 16
        cw(node, 0x02)
        cw(node, 0x00)
        assert state_of(node) == "SWITCH ON DISABLED"               # 12
        # option 0: disable drive function at once; option 2: once the joint has stopped
        node.sdo[0x605A].raw = 0
        enable_by_sdo(node)
        cw(node, 0x02)
        assert state_of(node) == "SWITCH ON DISABLED"
        node.sdo[0x605A].raw = 2
        enable_by_sdo(node)
        cw(node, 0x02)
        assert state_of(node) == "QUICK STOP ACTIVE"  # the joint still moves: braking
        # time passes only with SYNCs (lockstep): the brake stops the joint, then
        # the drive switches to "switch on disabled" by itself
        for _ in range(500):
            net.sync.transmit()
            if state_of(node) == "SWITCH ON DISABLED":
                break
        assert state_of(node) == "SWITCH ON DISABLED"
        assert abs(emu.backend.v[1]) < 0.01

        # fault: EMCY with its code to canopen's EMCY consumer, then fault reset
        enable_by_sdo(node)
        emu.inject_emcy(2, 0x2310)  # continuous over-current
        assert wait_until(lambda: any(e.code == 0x2310 for e in node.emcy.active))
        entry = node.emcy.active[-1]
        assert entry.register & 0x03 == 0x03  # generic + current
        assert wait_until(lambda: state_of(node) == "FAULT")        # 13, 14
        assert node.sdo[0x603F].raw == 0x2310
        assert node.sdo[0x1001].raw & 0x02
        cw(node, 0x0F)
        assert state_of(node) == "FAULT"      # no way out but a fault reset
        cw(node, 0x80)
        assert state_of(node) == "SWITCH ON DISABLED"               # 15
        assert wait_until(lambda: not node.emcy.active)             # EMCY 0x0000
        assert node.emcy.log[-1].code == 0x0000
        assert node.sdo[0x603F].raw == 0 and node.sdo[0x1001].raw == 0
        enable_by_sdo(node)
        # BaseNode402's own fault recovery (all by SDO here: no PDOs set up) walks from
        # FAULT back to OPERATION ENABLED
        emu.inject_emcy(2, 0x4310)
        assert wait_until(lambda: state_of(node) == "FAULT")
        assert node.is_faulted()
        node.reset_from_fault()
        assert node.state == "OPERATION ENABLED"
        assert node.emcy.log[-1].code == 0x0000


# ================================================================== (3) heartbeat
@pytest.mark.timeout(60)
def test_heartbeat_consumer_timeout_faults_and_6007_actions(channel: str) -> None:
    with (run_emulator("rehab3d", "cia402", channel) as emu,
          master(channel, 1) as (net, nodes), raw_bus(channel) as bus):
        node = nodes[0]
        node.sdo[0x6060].raw = 10
        node.sdo[0x1016][1].raw = (MASTER_ID << 16) | 300  # master, 300 ms
        assert node.sdo[0x6007].raw == 1
        # monitoring starts with the master's first heartbeat (CiA 301): none yet, no fault
        enable_by_sdo(node)
        time.sleep(0.4)
        assert state_of(node) == "OPERATION ENABLED"

        def heartbeat() -> can.broadcastmanager.CyclicSendTaskABC:
            return net.send_periodic(0x700 + MASTER_ID, b"\x05", 0.01)

        hb = heartbeat()
        time.sleep(0.4)
        assert state_of(node) == "OPERATION ENABLED"
        hb.stop()  # the master goes silent
        t0 = time.monotonic()
        assert wait_until(lambda: any(e.code == 0x8130 for e in node.emcy.active))
        assert 0.25 < time.monotonic() - t0 < 1.5
        assert node.emcy.active[-1].register & 0x11 == 0x11  # generic + communication
        assert wait_until(lambda: state_of(node) == "FAULT")
        assert node.sdo[0x603F].raw == 0x8130
        cw(node, 0x00)
        cw(node, 0x80)
        assert state_of(node) == "SWITCH ON DISABLED"

        # 0x6007 = 2: disable voltage; the error clears when the heartbeat returns
        node.sdo[0x6007].raw = 2
        hb = heartbeat()
        time.sleep(0.3)  # the drive has seen the master: monitoring armed
        enable_by_sdo(node)
        hb.stop()
        n_log = len(node.emcy.log)
        assert wait_until(lambda: state_of(node) == "SWITCH ON DISABLED")
        assert wait_until(lambda: len(node.emcy.log) > n_log)
        assert node.emcy.log[-1].code == 0x8130
        cw(node, 0x0F)  # not a shutdown: the drive stays disabled
        assert state_of(node) == "SWITCH ON DISABLED"
        hb = heartbeat()
        assert wait_until(lambda: node.emcy.log[-1].code == 0x0000)
        assert node.sdo[0x1001].raw == 0

        # 0x6007 = 3: quick stop (0x605A = 6: stays in quick stop active)
        node.sdo[0x6007].raw = 3
        enable_by_sdo(node)
        hb.stop()
        assert wait_until(lambda: state_of(node) == "QUICK STOP ACTIVE")
        # the repeated 0x0F that was in force does not re-enable; a new command does
        cw(node, 0x0F)
        assert state_of(node) == "QUICK STOP ACTIVE"
        cw(node, 0x00)
        assert state_of(node) == "SWITCH ON DISABLED"

        # 0x6007 = 0: no action, but the EMCY is still sent
        node.sdo[0x6007].raw = 0
        hb = heartbeat()
        time.sleep(0.3)  # the drive has seen the master: monitoring armed
        enable_by_sdo(node)
        hb.stop()
        n_log = len(node.emcy.log)
        assert wait_until(lambda: len(node.emcy.log) > n_log)
        assert node.emcy.log[-1].code == 0x8130
        assert state_of(node) == "OPERATION ENABLED"
        cw(node, 0x00)

        # heartbeat producer 0x1017 and the boot-up on reset
        node.sdo[0x1017].raw = 20
        while bus.recv(0.0) is not None:
            pass
        beats = []
        end = time.monotonic() + 0.3
        while time.monotonic() < end:
            msg = bus.recv(0.05)
            if msg is not None and msg.arbitration_id == 0x701:
                beats.append(msg.data[0])
        assert 5 <= len(beats) <= 20 and set(beats) == {0x7F}  # ~15; late if descheduled
        node.nmt.state = "OPERATIONAL"
        assert recv_until(bus, lambda m: m.arbitration_id == 0x701 and m.data[0] == 0x05)
        send(bus, 0x000, [0x81, 1])                                   # reset node
        assert recv_until(bus, lambda m: m.arbitration_id == 0x701 and m.data[0] == 0x00)
        assert node.sdo[0x1017].raw == 0 and node.sdo[0x1016][1].raw == 0  # defaults
        assert emu.drives[1].nmt == 0x7F


# ================================================================= (4) SDO aborts
@pytest.mark.timeout(60)
def test_sdo_abort_codes_and_segmented_transfers(channel: str) -> None:
    with (run_emulator("rehab3d", "cia402", channel) as emu,
          master(channel, 3) as (net, nodes), raw_bus(channel) as bus):
        node = nodes[0]

        def abort_code(fn: Callable[[], object]) -> int:
            with pytest.raises(SdoAbortedError) as info:
                fn()
            return info.value.code

        sdo = node.sdo
        assert abort_code(lambda: sdo.upload(0x2000, 0)) == 0x06020000
        assert abort_code(lambda: sdo.upload(0x1018, 9)) == 0x06090011
        assert abort_code(lambda: sdo.upload(0x6041, 1)) == 0x06090011
        assert abort_code(lambda: sdo.download(0x6041, 0, b"\x00\x00")) == 0x06010002
        assert abort_code(lambda: sdo.download(0x6060, 0, b"\x08")) == 0x06090030  # CSP
        assert sdo[0x6061].raw == 0  # display unchanged
        assert abort_code(lambda: sdo.download(0x605A, 0, b"\x03\x00")) == 0x06090030
        assert abort_code(lambda: sdo.download(0x6007, 0, b"\x04\x00")) == 0x06090031
        assert abort_code(lambda: sdo.download(0x6040, 0, b"\x06")) == 0x06070013
        assert abort_code(lambda: sdo.download(0x6040, 0, b"\x06\x00\x00")) == 0x06070012
        # PDO rules: the id only changes while the PDO is invalid, mapping only while
        # invalid with count 0, only mappable objects, at most 64 bits
        assert abort_code(lambda: setattr(sdo[0x1800][1], "raw", 0x40000190)) == 0x06090030
        assert abort_code(lambda: setattr(sdo[0x1A00][0], "raw", 0)) == 0x06090030
        sdo[0x1800][1].raw = 0xC0000183
        assert abort_code(lambda: setattr(sdo[0x1A00][1], "raw", 0x60410010)) == 0x06090030
        sdo[0x1A00][0].raw = 0
        assert abort_code(lambda: setattr(sdo[0x1A00][1], "raw", 0x60400010)) == 0x06040041
        assert abort_code(lambda: setattr(sdo[0x1A00][1], "raw", 0x60640010)) == 0x06040043
        assert abort_code(lambda: setattr(sdo[0x1A00][1], "raw", 0x30000010)) == 0x06020000
        for sub in (1, 2, 3):
            sdo[0x1A00][sub].raw = 0x60640020
        assert abort_code(lambda: setattr(sdo[0x1A00][0], "raw", 3)) == 0x06040042
        assert abort_code(lambda: setattr(sdo[0x1A00][0], "raw", 9)) == 0x06090031
        assert abort_code(lambda: setattr(sdo[0x1800][1], "raw", 0x40000183)) == 0x06090030
        assert abort_code(lambda: setattr(sdo[0x1800][2], "raw", 252)) == 0x06090030
        sdo[0x1A00][0].raw = 2
        assert abort_code(lambda: setattr(sdo[0x1800][1], "raw", 0x40000701)) == 0x06090030
        sdo[0x1800][1].raw = 0x40000183
        assert abort_code(lambda: setattr(sdo[0x1800][1], "raw", 0x40000283)) == 0x06090030
        assert abort_code(lambda: setattr(sdo[0x1800][3], "raw", 10)) == 0x06090030
        # two consumers of one node
        sdo[0x1016][1].raw = (MASTER_ID << 16) | 100
        assert abort_code(lambda: setattr(sdo[0x1016][2], "raw",
                                          (MASTER_ID << 16) | 200)) == 0x06040043
        assert abort_code(lambda: setattr(sdo[0x1005], "raw", 0x40000080)) == 0x06090030

        # segmented download of a small value (forced) and read-back
        sdo.download(0x6071, 0, struct.pack("<h", -123), force_segment=True)
        assert sdo[0x6071].raw == -123
        # toggle-bit error and block transfer, by raw frames (to node 2: canopen's client
        # for node 3 would queue the answers as its own)
        while bus.recv(0.0) is not None:
            pass
        send(bus, 0x602, [0x40, 0x08, 0x10, 0, 0, 0, 0, 0])          # upload 0x1008
        reply = recv_until(bus, lambda m: m.arbitration_id == 0x582)
        assert reply.data[0] == 0x41 and struct.unpack_from("<I", reply.data, 4)[0] == 34
        send(bus, 0x602, [0x70, 0, 0, 0, 0, 0, 0, 0])                # toggle 1, not 0
        reply = recv_until(bus, lambda m: m.arbitration_id == 0x582)
        assert reply.data[0] == 0x80
        assert struct.unpack_from("<I", reply.data, 4)[0] == 0x05030000
        send(bus, 0x602, [0xA4, 0x08, 0x10, 0, 0x7F, 0, 0, 0])       # block upload
        reply = recv_until(bus, lambda m: m.arbitration_id == 0x582)
        assert struct.unpack_from("<I", reply.data, 4)[0] == 0x05040001
        # a segmented download to a constant string is refused at its initiation (by raw
        # frames: canopen 2.4's WritableStream, aborted in __init__, later sends a stray
        # end segment from its __del__ — and can deadlock in Network.send_message)
        send(bus, 0x602, [0x21, 0x08, 0x10, 0, 13, 0, 0, 0])
        reply = recv_until(bus, lambda m: m.arbitration_id == 0x582)
        assert reply.data[0] == 0x80
        assert struct.unpack_from("<I", reply.data, 4)[0] == 0x06010002
        send(bus, 0x602, [0x00, 0x41, 0x42, 0, 0, 0, 0, 0])          # segment, no transfer
        reply = recv_until(bus, lambda m: m.arbitration_id == 0x582)
        assert struct.unpack_from("<I", reply.data, 4)[0] == 0x05040001
        assert emu.stats.sdo_aborts >= 20
        assert sdo[0x1000].raw == 0x00020192  # the server still answers
        # NMT stopped: no SDO answers at all
        node.nmt.state = "STOPPED"
        with pytest.raises(canopen.sdo.SdoCommunicationError):
            sdo.upload(0x1000, 0)


# ===================================================================== (5) MIT
def _mit_reply(bus: can.BusABC, motor_id: int, limits: mit.AKLimits,
               timeout: float = 1.0) -> mit.MITReply | None:
    msg = recv_until(bus, lambda m: m.arbitration_id == MIT_MASTER_ID and m.data[0] == motor_id,
                     timeout)
    return None if msg is None else mit.unpack_reply(bytes(msg.data), limits)


@pytest.mark.timeout(60)
def test_mit_command_reply_law_and_limp_on_timeout(channel: str) -> None:
    config = [{"direction": -1, "gear_ratio": 2.0}, {}, {"ak_model": "AK80-6"}]
    with run_emulator("rehab3d", "ak_mit", channel, config=config) as emu, \
            raw_bus(channel) as bus:
        plant = emu.backend
        cfg = emu.motor_configs[0]
        lim = mit.AK_MODELS["AK80-9"]
        q_p = mit.quantum(lim, "p_rad")
        # rest mode: a command is neither applied nor answered
        send(bus, 1, mit.pack_command(0.0, 0.0, 0.0, 0.0, 1.0, lim))
        assert _mit_reply(bus, 1, lim, 0.1) is None
        # enter motor mode: answered at once with the plant's position in the motor frame
        send(bus, 1, mit.ENTER_MOTOR_MODE)
        reply = _mit_reply(bus, 1, lim)
        assert reply.p_rad == pytest.approx(-2.0 * plant.q[0], abs=q_p)
        assert reply.v_rad_s == pytest.approx(0.0, abs=mit.quantum(lim, "v_rad_s"))
        # the step waits for every motor; motors 2, 3 stay in rest mode (no replies)
        steps = emu.stats.plant_steps
        p_m = -2.0 * plant.q[0]
        cmd = mit.unpack_command(mit.pack_command(p_m + 0.1, 0.0, 10.0, 0.5, 0.25, lim), lim)
        with emu.paused():  # one burst, whatever the scheduler does
            for _ in range(3):  # three commands → three replies after the step
                send(bus, 1, mit.pack_command(*cmd, lim))
            send(bus, 2, mit.pack_command(0.0, 0.0, 0.0, 0.0, 0.0, lim))
            send(bus, 3, mit.pack_command(0.0, 0.0, 0.0, 0.0, 0.0, mit.AK_MODELS["AK80-6"]))
        replies = [_mit_reply(bus, 1, lim) for _ in range(3)]
        assert all(r is not None for r in replies)
        assert _mit_reply(bus, 1, lim, 0.05) is None
        assert emu.stats.plant_steps == steps + 1
        # the law, in the motor frame, at the state before the step (at rest then)
        tau_m = cmd.kp * (cmd.p_rad - p_m) + cmd.kd * (cmd.v_rad_s - 0.0) + cmd.t_nm
        assert replies[0].t_nm == pytest.approx(tau_m, abs=mit.quantum(lim, "t_nm"))
        assert plant.tau_cmd[0] == pytest.approx(-2.0 * emu.drives[1].tau_m, abs=1e-12)
        # ... and the state after it, in the motor frame
        assert replies[0].p_rad == pytest.approx(cfg.motor_rad(plant.q[0]), abs=q_p)
        assert replies[0].v_rad_s == pytest.approx(-2.0 * plant.v[0],
                                                   abs=mit.quantum(lim, "v_rad_s"))
        assert replies[0] == replies[1] == replies[2]
        # one motor alone: the step comes after the step timeout
        t0 = time.monotonic()
        send(bus, 1, mit.pack_command(*cmd, lim))
        assert _mit_reply(bus, 1, lim, 2.0) is not None
        assert time.monotonic() - t0 >= STEP_TIMEOUT_S
        assert emu.stats.plant_steps == steps + 2
        # set zero: the position now reads 0
        send(bus, 1, mit.SET_ZERO)
        assert _mit_reply(bus, 1, lim).p_rad == pytest.approx(0.0, abs=q_p)
        # CAN timeout: after 100 ms without a frame kp, kd, τ are zeroed — limp, not braked
        send(bus, 1, mit.pack_command(0.0, 0.0, 20.0, 1.0, 2.0, lim))
        assert _mit_reply(bus, 1, lim, 2.0) is not None  # stepped by the timeout
        assert wait_until(lambda: emu.drives[1].limp, 1.0)
        motor = emu.drives[1]
        assert (motor.kp, motor.kd, motor.t_ff) == (0.0, 0.0, 0.0)
        with emu.paused():
            send(bus, 2, mit.pack_command(0.0, 0.0, 0.0, 0.0, 0.0, lim))
            send(bus, 3, mit.pack_command(0.0, 0.0, 0.0, 0.0, 0.0, lim))
        assert wait_until(lambda: emu.stats.plant_steps == steps + 4)
        assert plant.tau_cmd[0] == 0.0 and plant.brake_mask == (False, False, False)
        # exit motor mode: no reply, zero torque
        send(bus, 1, mit.EXIT_MOTOR_MODE)
        send(bus, 1, mit.pack_command(0.0, 0.0, 0.0, 0.0, 1.0, lim))
        assert _mit_reply(bus, 1, lim, 0.1) is None


# ================================================================ (6) bad frames
@pytest.mark.timeout(60)
def test_bad_frames_are_counted_and_the_thread_lives(channel: str) -> None:
    with run_emulator("rehab3d", "cia402", channel) as emu, raw_bus(channel) as bus:
        send(bus, 0x000, [0x01, 1])                   # node 1 operational (RPDO1 valid)
        bad = [
            (0x601, [0x40, 0x00, 0x10, 0, 0, 0, 0]),  # SDO, 7 bytes
            (0x000, [0x01]),                          # NMT, 1 byte
            (0x000, [0x07, 0]),                       # NMT, unknown command
            (0x080, [1, 2, 3]),                       # SYNC, 3 bytes
            (0x123, [1, 2]),                          # nobody's id
            (0x201, [0x0F, 0, 0]),                    # RPDO1 of node 1, 3 bytes not 4
            (0x701 + 9, [5, 5]),                      # heartbeat, 2 bytes
        ]
        for cob, data in bad:
            send(bus, cob, data)
        bus.send(can.Message(arbitration_id=0x601, data=bytes(8), is_extended_id=True))
        bus.send(can.Message(arbitration_id=0x181, is_remote_frame=True, dlc=8,
                             is_extended_id=False))
        assert wait_until(lambda: emu.stats.bad_frames == len(bad) + 2)
        assert emu.stats.bad_by_reason["unknown id"] == 2
        assert emu.stats.bad_by_reason["remote frame"] == 1
        assert emu.stats.bad_by_reason["rpdo length"] == 1
        assert emu.alive and emu.error is None
        send(bus, 0x601, [0x40, 0x00, 0x10, 0, 0, 0, 0, 0])
        reply = recv_until(bus, lambda m: m.arbitration_id == 0x581)
        assert reply is not None and reply.data[0] == 0x43
    with run_emulator("rehab3d", "ak_mit", channel + "-mit") as emu, \
            raw_bus(channel + "-mit") as bus:
        send(bus, 1, [0xFF] * 5)
        assert wait_until(lambda: emu.stats.bad_by_reason["mit length"] == 1)
        assert emu.alive


@pytest.mark.timeout(60)
def test_an_exception_in_the_thread_is_reraised_on_exit(channel: str) -> None:
    class Boom(RuntimeError):
        pass

    def explode(*_: object) -> None:
        raise Boom("plant failed")

    with pytest.raises(Boom), run_emulator("rehab3d", "cia402", channel) as emu, \
            raw_bus(channel) as bus:
        emu.backend.write_joints = explode
        send(bus, 0x080, [])
        assert wait_until(lambda: not emu.alive)
        assert isinstance(emu.error, Boom)


# ================================================================= (7) power cut
@pytest.mark.timeout(60)
def test_power_cut_disables_brakes_and_silences_motors(channel: str) -> None:
    with run_emulator("rehab3d", "cia402", channel) as emu, master(channel, 1) as (net, nodes):
        node = nodes[0]
        node.sdo[0x6060].raw = 10
        node.sdo[0x6071].raw = 100
        enable_by_sdo(node)
        net.sync.transmit()
        assert wait_until(lambda: emu.stats.plant_steps >= 1)
        assert node.sdo[0x6077].raw == 100
        emu.power_cut()
        sw = node.sdo[0x6041].raw
        assert sw & 0x4F == 0x40 and not sw & 0x10   # switch on disabled, no voltage
        net.sync.transmit()
        assert wait_until(lambda: emu.stats.plant_steps >= 2)
        assert node.sdo[0x6077].raw == 0
        assert emu.backend.brake_mask == (True, True, True)
        assert np.all(emu.backend.tau_cmd == 0.0)
        cw(node, 0x06)
        assert state_of(node) == "SWITCH ON DISABLED"  # no switching on without power
        emu.power_restore()
        cw(node, 0x06)
        assert state_of(node) == "READY TO SWITCH ON"
        assert node.sdo[0x6041].raw & 0x10
    with run_emulator("rehab3d", "ak_mit", channel + "-mit") as emu, \
            raw_bus(channel + "-mit") as bus:
        lim = mit.AK_MODELS["AK80-9"]
        send(bus, 1, mit.ENTER_MOTOR_MODE)
        assert _mit_reply(bus, 1, lim) is not None
        emu.power_cut()
        with emu.paused():
            for motor in (1, 2, 3):
                send(bus, motor, mit.pack_command(0.0, 0.0, 0.0, 0.0, 3.0, lim))
        assert wait_until(lambda: emu.stats.plant_steps >= 1)
        assert _mit_reply(bus, 1, lim, 0.1) is None
        assert emu.backend.brake_mask == (True, True, True)
        assert np.all(emu.backend.tau_cmd == 0.0)


# ============================================================ (8) one thread
@pytest.mark.timeout(60)
@pytest.mark.parametrize("protocol", ["cia402", "ak_mit"])
def test_all_drives_run_in_one_thread(channel: str, protocol: str) -> None:
    before = threading.active_count()
    with run_emulator("exo5", protocol, channel) as emu:
        assert len(emu.node_ids) == 5
        assert threading.active_count() == before + 1
    assert threading.active_count() == before
    assert not emu.alive


# ================================================================ configuration
def test_motor_configs_resolve_defaults_and_units() -> None:
    robot = load_robot("rehab3d")
    cfgs = motor_configs(robot)
    assert [c.rated_torque_nm for c in cfgs] == [60.0, 100.0, 60.0]
    c = motor_configs(robot, {"gear_ratio": 50, "direction": -1})[1]
    assert c.rated_torque_mnm == 2000
    assert c.joint_torque_nm(c.per_mille(-37.0)) == pytest.approx(-37.0, abs=0.1)
    assert c.joint_rad(c.counts(0.3)) == pytest.approx(0.3, abs=2 * math.pi / 65536 / 50)
    assert c.counts(0.3) < 0
    by_node = motor_configs(robot, {1: MotorConfig(), 2: {"gear": 2.0}, 3: {}})
    assert by_node[1].gear_ratio == 2.0
    with pytest.raises(ValueError, match="unknown motor setting"):
        motor_configs(robot, {"gearratio": 2})
    with pytest.raises(ValueError, match="3 entries"):
        motor_configs(robot, [{}, {}])
    with pytest.raises(ValueError):
        run_emulator("rehab3d", "cia402", "never-started", [1, 2]).__enter__()


# ----------------------------------------------------- several channels, sensor nodes
def test_one_queue_serves_every_channel_in_send_order(channel: str) -> None:
    """The emulator's buses share one receive queue: frames from two channels come out
    of one `recv` in the order they were sent, each naming its channel."""
    from device.can.emulator import _open_buses

    a, b = f"{channel}-a", f"{channel}-b"
    buses = _open_buses([a, b])
    try:
        with raw_bus(a) as ta, raw_bus(b) as tb:
            for k in range(6):
                send(ta if k % 2 == 0 else tb, 0x100 + k, [k])
            got = [buses[0].recv(1.0) for _ in range(6)]
            assert [(m.arbitration_id, m.channel) for m in got] == [
                (0x100 + k, a if k % 2 == 0 else b) for k in range(6)]
            assert buses[1].recv(0.0) is None  # one queue: nothing left
            buses[1].send(can.Message(arbitration_id=0x55, data=b"", is_extended_id=False))
            assert ta.recv(0.05) is None and tb.recv(1.0).arbitration_id == 0x55
    finally:
        for bus in buses:
            bus.shutdown()


def _start(bus: can.BusABC, node: int = 0) -> None:
    send(bus, 0x000, [0x01, node])


@pytest.mark.timeout(60)
def test_two_drive_channels_step_the_plant_once_per_cycle(channel: str) -> None:
    """exo5 on two channels (joints 1-3, 4-5): NMT stays on its channel; the plant steps
    when both channels have had their SYNC, and each channel's TPDOs carry the state
    after that step; a channel that stays silent delays the step by the step timeout."""
    a, b = f"{channel}-a", f"{channel}-b"
    with raw_bus(a) as ba, raw_bus(b) as bb, \
            run_emulator("exo5", "cia402", [a, a, a, b, b]) as emu:
        assert emu.channels == (a, b) and emu.node_ids == [1, 2, 3, 4, 5]
        assert recv_until(ba, lambda m: m.arbitration_id == 0x701) is not None
        assert recv_until(bb, lambda m: m.arbitration_id == 0x704) is not None
        _start(ba)
        assert wait_until(lambda: emu.drives[1].nmt == 0x05)
        settle(emu)
        assert emu.drives[4].nmt == 0x7F and emu.drives[5].nmt == 0x7F  # B not started
        _start(bb)
        assert wait_until(lambda: emu.drives[5].nmt == 0x05)
        steps = emu.stats.plant_steps
        for _ in range(10):
            with emu.paused():
                send(ba, 0x080, [])
                send(bb, 0x080, [])
            assert recv_until(bb, lambda m: m.arbitration_id == 0x185) is not None
        assert emu.stats.plant_steps == steps + 10
        while ba.recv(0.05) is not None:  # A's TPDOs of those cycles
            pass
        # only channel A's SYNC: the step comes after the step timeout, then A's TPDOs
        t0 = time.monotonic()
        send(ba, 0x080, [])
        assert recv_until(ba, lambda m: m.arbitration_id == 0x181, 2.0) is not None
        assert emu.stats.plant_steps == steps + 11
        assert time.monotonic() - t0 >= STEP_TIMEOUT_S


@pytest.mark.timeout(60)
def test_a_sensor_node_reports_the_plants_force_and_grip_in_int16_counts(channel: str
                                                                         ) -> None:
    """The force (3 × INT16, 0.01 N) and grip (1 × INT16) sensor nodes: boot-up, no TPDO
    before NMT start, then one TPDO per SYNC with the plant's reading after the step,
    rounded to counts and saturating at INT16; the SDO server answers 0x1000 (CiA 404)
    and refuses writes."""
    from device.backend import HumanInput
    from device.can.emulator import SensorSpec

    d, s = f"{channel}-drives", f"{channel}-sensors"
    sensors = [SensorSpec("force", 10, s, 1, (0.01,)),
               SensorSpec("grip", 11, s, 1, (0.001,), full_scale_n=200.0)]
    with raw_bus(d) as bd, raw_bus(s) as bs, \
            run_emulator("rehab3d", "cia402", d, sensors=sensors) as emu:
        assert emu.backend.grip_full_scale_n == 200.0
        assert recv_until(bs, lambda m: m.arbitration_id == 0x70A and m.data == b"\x00")
        hand = emu.robot.fk(emu.backend.q)
        emu.set_human(HumanInput(target=hand + np.array([0.0, 0.02, 0.0]),
                                 stiffness_n_per_m=1000.0, grip=0.2))
        send(bs, 0x080, [])
        assert recv_until(bs, lambda m: m.arbitration_id == 0x18A, timeout=0.2) is None
        _start(bs)
        _start(bd)
        assert wait_until(lambda: emu.sensors[10].nmt == 0x05)
        for _ in range(3):
            with emu.paused():
                send(bd, 0x080, [])
                send(bs, 0x080, [])
            f = recv_until(bs, lambda m: m.arbitration_id == 0x18A)
            g = recv_until(bs, lambda m: m.arbitration_id == 0x18B)
            with emu.paused():
                r = emu.reading()
            assert len(f.data) == 6 and len(g.data) == 2
            counts = struct.unpack("<3h", f.data)
            assert np.allclose(np.array(counts) * 0.01, r.force_n, atol=0.005)
            assert abs(counts[1]) > 1000  # the 2 cm pull: ~20 N
            assert struct.unpack("<h", g.data)[0] == 0x7FFF  # 40 N at 1 mN/count: saturated
        assert emu.sensors[11].saturated == 3
        send(bs, 0x60A, [0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])
        up = recv_until(bs, lambda m: m.arbitration_id == 0x58A)
        assert up.data[0] == 0x43 and struct.unpack("<I", up.data[4:])[0] == 0x194
        send(bs, 0x60A, [0x23, 0x00, 0x10, 0x00, 1, 0, 0, 0])
        ab = recv_until(bs, lambda m: m.arbitration_id == 0x58A)
        assert ab.data[0] == 0x80 and struct.unpack("<I", ab.data[4:])[0] == 0x06010002
        send(bs, 0x60A, [0x40, 0x00, 0x20, 0x00, 0, 0, 0, 0])
        ab = recv_until(bs, lambda m: m.arbitration_id == 0x58A)
        assert struct.unpack("<I", ab.data[4:])[0] == 0x06020000


def test_sensor_and_channel_refusals() -> None:
    from device.can.emulator import Emulator, SensorSpec

    with pytest.raises(ValueError, match="cannot share their channel"):
        Emulator("rehab3d", "ak_mit", "c", sensors=[SensorSpec("force", 10, "c")])
    with pytest.raises(ValueError, match="distinct"):
        Emulator("rehab3d", "cia402", "c", sensors=[SensorSpec("grip", 3, "s")])
    with pytest.raises(ValueError, match="one per joint"):
        Emulator("exo5", "cia402", ["a", "b"])
    with pytest.raises(ValueError, match="needs 1 or 3"):
        SensorSpec("force", 10, "s", scale_n_per_count=(0.01, 0.01))
    with pytest.raises(ValueError, match="tpdo must be 1..4"):
        SensorSpec("grip", 10, "s", tpdo=5)

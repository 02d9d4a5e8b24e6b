#!/usr/bin/env node
// run_image.mjs - one RP2040 in rp2040js: boot ROM + a Pico SDK flash image, its host link (UART0,
// or USB CDC) on stdin/stdout.
//
//   node run_image.mjs --bootrom rp2040-bootrom-b1.bin --image swarmform_pico.bin|.uf2
//                      [--link uart|usb] [--baud 921600|0] [--idle freeze|wall] [--trace]
//                      [--fn name=0xADDR,...] [--prof FILE]
//
// --link uart (default): the image of `--link uart --core 0`, its UART0 is the link, as follows.
// Bytes read from stdin enter UART0's RX FIFO one per character time (10 bit times, 8N1) of
// --baud in EMULATED time; bytes the firmware writes to UART0 leave on stdout one per character
// time as well (rp2040js itself has no TX FIFO: the firmware's writes take no time, the wire does).
// --baud 0: no wire time: RX bytes enter the FIFO as soon as it has room, TX bytes leave at once
// (bench/firmware.py measures the board's own cycles that way).
// A byte due while the RX FIFO (32 bytes) is full waits on the line one more character time, as
// RTS flow control would hold it, and stats.rxStalls counts it: a real PL011 without flow control
// would overrun and lose it, so a firmware that keeps up (the pico port's RX interrupt ring) has 0.
//
// --link usb: the image of `--link usb --core 0` (stdio_usb, TinyUSB's CDC device; its USB IRQ and
// the port loop share core 0).  rp2040js's USB CDC host model (USBCDC) enumerates it (bus reset,
// SET_ADDRESS, the configuration descriptor, SET_CONFIGURATION) and asserts DTR|RTS
// (SET_CONTROL_LINE_STATE), which is what the firmware waits for before its HELLO.  Bytes read from
// stdin go out in bulk OUT packets of up to the endpoint's size as soon as the device has armed its
// OUT endpoint (USBCDC's own OUT handler answers an armed endpoint at once, with a zero-length
// packet when it has nothing: here the request waits for data, as a host NAKs, so an idle board
// takes no interrupt every few microseconds); what the device sends in bulk IN packets goes to
// stdout.  Full speed has no baud rate: each packet (either way, control packets too) takes its
// bus time at 12 Mbit/s, (payload + 13 bytes of token, SYNC, PID, CRC, handshake) * 8 bits, as its
// transfer delay in emulated time (rp2040js's own model is a fixed 10 us), and nothing else is paced:
// no 1 ms frame scheduling, no host OS latency (neither is in the firmware's control).  --baud is
// ignored.  "Waiting for the host" is then: the bulk OUT request waits for stdin, no packet is on the
// bus, and the firmware has read the timer (TIMERAWL/TIMELR) USB_IDLE_POLLS times with no packet
// either way and no spin lock taken (stdio_usb's mutex around every byte read or written,
// TinyUSB's critical sections, the alarm pool's IRQ).  stdio_get_until's idle poll, an empty FIFO,
// time_reached, busy_wait_us(1), reads the timer about 2.4 times an emulated microsecond and takes
// no lock; between the board's last input byte and its answer (the policy, the frame codec) at
// most 5 timer reads were counted (N = 10, 100 ticks).
//
// Emulated time is the CPU's cycles at clk_sys (as the firmware set the PLL up: 125 MHz with the
// SDK's defaults).  When the firmware only polls an empty RX FIFO (USB: waits for the host, above):
//   - with bytes still due (RX or TX on the wire, USB packets on the bus), the clock jumps to the
//     next byte's (packet's) time (the poll loop has no other effect: the same run, only faster);
//   - with nothing due, --idle freeze (default) stops the clock until stdin brings bytes: the
//     board's timeouts do not run while the host is silent, as in a lockstep run; --idle wall lets
//     the clock run on by the wall time that passed (the board's layer timeouts fire in real time).
//
// --control-fd N: lines read from that fd steer the clock: "advance MS AFTER FRAMES" lets it run MS
// milliseconds further even while the board waits for the host, once the first AFTER bytes of
// stdin have entered the RX FIFO (USB: reached the device's OUT buffer) and the board waits again,
// if by then the board has written no more than FRAMES frames (a lockstep world's layer close: the
// board's own layer deadline passes, as on the native engines' clock, after the frames the host
// sent before the close; a close the board has already moved past, by a frame the host had not yet
// read, is dropped).
//
// --trace writes lines to stderr: "rx <cycles> <nanos>" when the first byte of an input frame (the
// byte after a 0x00, and the first one) enters the FIFO (USB: its packet reaches the device),
// "tx <cycles> <nanos>" when the firmware writes a frame's 0x00 (USB: its packet reaches the host),
// "usb connected <cycles> <nanos>" when enumeration and DTR are done; with --fn, "fn <name>
// <cycles>" each time one of those functions returns (cycles from its entry to the return).  At
// exit (stdin closed) and on SIGTERM a line "stats {json}" (cycles, emulated nanos, wall ms,
// clk_sys, the firmware's baud rate, the link; USB: packets each way, when DTR came) goes to
// stderr.
//
// Cycle model (rp2040js): one cycle per instruction plus its documented extras (loads/stores +1,
// APB peripheral access +3/+4, SIO 0, taken branches, multi-cycle instructions); instruction
// fetch costs nothing, wherever the code is: no XIP cache, no QSPI flash wait states, no bus
// contention between the core, DMA and the second core (not emulated).
import { readFileSync } from 'node:fs';
import { Socket } from 'node:net';
import { RP2040, ConsoleLogger, LogLevel, USBCDC } from 'rp2040js';

const FLASH_START = 0x10000000;
const UARTDR = 0x0;
const UARTFR = 0x18;
const IDLE_POLLS = 64; // consecutive reads of an empty RX FIFO's flags that mean "waiting for input"
const USB_IDLE_POLLS = 1024; // timer reads, no USB packet, no spin lock taken: the same (USB)
const TIMERAWL = 0x28;
const TIMELR = 0x0c;
const SIO_SPINLOCK0 = 0x100;
const SIO_SPINLOCK31 = 0x17c;
const USB_BUF_AVAILABLE = 1 << 10;
const USB_BUF_LEN = 0x3ff;

function parseArgs(argv) {
  const a = { link: 'uart', baud: 921600, idle: 'freeze', trace: false, fn: [], controlFd: -1, prof: null };
  for (let i = 0; i < argv.length; i++) {
    const [k, inline] = argv[i].split('=', 2);
    const val = () => (argv[i].includes('=') ? argv[i].slice(k.length + 1) : argv[++i]);
    if (k === '--bootrom') a.bootrom = val();
    else if (k === '--image') a.image = val();
    else if (k === '--link') a.link = val();
    else if (k === '--baud') a.baud = Number(val());
    else if (k === '--idle') a.idle = val();
    else if (k === '--trace') a.trace = true;
    else if (k === '--control-fd') a.controlFd = Number(val());
    else if (k === '--prof') a.prof = val();
    else if (k === '--fn') {
      for (const item of val().split(',').filter(Boolean)) {
        const [name, addr] = item.split('=');
        a.fn.push([name, Number(addr) & ~1]);
      }
    } else {
      void inline;
      throw new Error(`unknown argument ${argv[i]}`);
    }
  }
  if (!a.bootrom || !a.image) throw new Error('--bootrom and --image are required');
  if (!(a.baud >= 0)) throw new Error('--baud: a rate in bit/s, or 0 for no wire time');
  if (!['freeze', 'wall'].includes(a.idle)) throw new Error('--idle: freeze or wall');
  if (!['uart', 'usb'].includes(a.link)) throw new Error('--link: uart or usb');
  return a;
}

function loadImage(mcu, path) {
  const data = readFileSync(path);
  if (path.endsWith('.uf2')) {
    for (let off = 0; off + 512 <= data.length; off += 512) {
      const b = data.subarray(off, off + 512);
      if (b.readUInt32LE(0) !== 0x0a324655 || b.readUInt32LE(4) !== 0x9e5d5157) continue;
      const addr = b.readUInt32LE(12);
      const size = b.readUInt32LE(16);
      mcu.flash.set(b.subarray(32, 32 + size), addr - FLASH_START);
    }
  } else {
    mcu.flash.set(data, 0); // a .bin: the flash image from 0x10000000
  }
}

const args = parseArgs(process.argv.slice(2));
const mcu = new RP2040();
mcu.logger = new ConsoleLogger(LogLevel.Error);
const rom = readFileSync(args.bootrom);
mcu.loadBootrom(new Uint32Array(rom.buffer, rom.byteOffset, rom.byteLength >> 2));
loadImage(mcu, args.image);
const { core, clock } = mcu;
// As rp2040js's own demo: start at boot2 in flash (the ROM's reset path would have the core wait
// for the SSI boot it does not fully model); boot2 sets XIP up and enters the SDK's crt0.
core.PC = FLASH_START;
const uart = mcu.uart[0];
let fwBaud = 0;
uart.onBaudRateChange = (b) => { fwBaud = b; };

// ---- the wire ------------------------------------------------------------------------------------
const charNanos = () => (args.baud > 0 ? 10e9 / args.baud : 0);
const rxQueue = []; // input bytes not yet on the wire (chunks of Buffer)
let rxHead = null; let rxPos = 0; let rxPending = 0;
let rxInFlight = false; // a byte is on the wire (its alarm is set)
let rxAtFrameStart = true;
let rxDelivered = 0; // input bytes in the board's hands (UART RX FIFO, USB OUT buffer)
let stdinEnded = false;
const txQueue = []; // bytes written by the firmware, not yet off the wire
let txInFlight = false;
let outBuf = [];
const trace = args.trace ? (s) => process.stderr.write(s + '\n') : null;

function nextRxByte() {
  while (rxHead === null || rxPos >= rxHead.length) {
    if (!rxQueue.length) return -1;
    rxHead = rxQueue.shift(); rxPos = 0;
  }
  rxPending--;
  return rxHead[rxPos++];
}

function noteIn(byte) {
  if (trace && rxAtFrameStart) trace(`rx ${core.cycles} ${clock.nanos}`);
  rxAtFrameStart = byte === 0;
  rxDelivered++;
}

function deliver(byte) {
  noteIn(byte);
  uart.feedByte(byte);
}

function fromBoard(b) { // a byte the board wrote (UART: to UARTDR; USB: its packet reached the host)
  stats.tx_bytes++;
  if (b === 0) stats.tx_frames++;
  if (trace && b === 0) {
    trace(`tx ${core.cycles} ${clock.nanos}`);
    if (profCycles) trace(`prof ${[...profNames.map((n, i) => (profCycles[i] ? `${n}=${profCycles[i]}` : '')), ...[...profOther].map(([r, c]) => `${r}=${c}`)].filter(Boolean).join(',')}`);
  }
}

const rxAlarm = clock.createAlarm(() => {
  rxInFlight = false;
  if (uart.rxFIFO.full) { // the firmware is behind: hold the line (as RTS would), count it
    stats.rxStalls++;
    rxInFlight = true; rxAlarm.schedule(charNanos());
    return;
  }
  const b = nextRxByte();
  if (b >= 0) deliver(b);
  startRx();
});

function startRx() {
  if (usb) { serveOut(); return; }
  if (rxInFlight || rxPending === 0) return;
  if (args.baud === 0) {
    while (rxPending > 0 && !uart.rxFIFO.full) deliver(nextRxByte());
    return;
  }
  rxInFlight = true;
  rxAlarm.schedule(charNanos());
}

const stats = { link: args.link, cycles: 0, nanos: 0, wall_ms: 0, clk_sys: 0, fw_baud: 0, rx_bytes: 0,
  tx_bytes: 0, rxStalls: 0, skipped_nanos: 0, frozen_ms: 0, tx_frames: 0, advances: 0 };

const txAlarm = clock.createAlarm(() => {
  outBuf.push(txQueue.shift());
  if (txQueue.length) txAlarm.schedule(charNanos()); else txInFlight = false;
});

let emptyPolls = 0;
const idlePolls = args.link === 'usb' ? USB_IDLE_POLLS : IDLE_POLLS;
if (args.link === 'uart') {
  uart.onByte = (b) => {
    fromBoard(b);
    if (args.baud === 0) { outBuf.push(b); return; }
    txQueue.push(b);
    if (!txInFlight) { txInFlight = true; txAlarm.schedule(charNanos()); }
  };
  const uartRead = uart.readUint32.bind(uart);
  uart.readUint32 = (offset) => {
    if (offset === UARTFR) {
      if (uart.rxFIFO.empty) emptyPolls++; else emptyPolls = 0;
    } else if (offset === UARTDR) {
      emptyPolls = 0;
      const v = uartRead(offset);
      if (args.baud === 0) startRx(); // top the FIFO up at once
      return v;
    }
    return uartRead(offset);
  };
}

// ---- the USB CDC link (--link usb) ---------------------------------------------------------------
const usbPacketMicros = (n) => (n + 13) * 8 / 12; // a full-speed packet's bus time, 12 Mbit/s
let outPending = 0; // the size of the device's armed bulk OUT buffer, waiting for stdin (0: none)
function serveOut() {
  if (outPending === 0 || rxPending === 0) return;
  const buf = new Uint8Array(Math.min(outPending, rxPending));
  for (let i = 0; i < buf.length; i++) buf[i] = nextRxByte();
  outPending = 0;
  usb.ctrl.endpointReadDone(usb.cdc.outEndpoint, buf, usbPacketMicros(buf.length));
}
function usbBusy() { // a packet on the bus, either way
  const { endpointReadAlarms: r, endpointWriteAlarms: w } = usb.ctrl;
  for (let i = 0; i < r.length; i++) if (r[i].buffers.length || w[i].buffers.length) return true;
  return false;
}
const usb = args.link === 'usb' ? (() => {
  const ctrl = mcu.usbCtrl;
  const cdc = new USBCDC(ctrl); // enumerates the device and sets DTR | RTS (see the header)
  Object.assign(stats, { usb_out_packets: 0, usb_in_packets: 0, usb_connected_nanos: -1 });
  cdc.onDeviceConnected = () => {
    stats.usb_connected_nanos = clock.nanos;
    trace?.(`usb connected ${core.cycles} ${clock.nanos}`);
  };
  cdc.onSerialData = (buf) => {
    emptyPolls = 0;
    stats.usb_in_packets++;
    for (const b of buf) { fromBoard(b); outBuf.push(b); }
  };
  ctrl.onEndpointRead = (ep, size) => { // the device armed an OUT buffer of `size` bytes
    if (ep !== cdc.outEndpoint) return; // EP0 OUT (a status stage): nothing to send, as USBCDC
    outPending = size;
    serveOut();
  };
  const finishRead = ctrl.finishRead.bind(ctrl);
  ctrl.finishRead = (ep, buffer) => { // an OUT packet reaches the device's buffer
    emptyPolls = 0;
    if (ep === cdc.outEndpoint) {
      stats.usb_out_packets++;
      for (const b of buffer) noteIn(b);
    }
    finishRead(ep, buffer);
  };
  const dpramUpdated = ctrl.DPRAMUpdated.bind(ctrl);
  ctrl.DPRAMUpdated = (offset, value) => { // an IN buffer handed to the controller: its bus time
    if (value & USB_BUF_AVAILABLE && offset >= 0x80 && offset < 0x100 && !(offset & 4)) {
      ctrl.writeDelayMicroseconds = usbPacketMicros(value & USB_BUF_LEN);
    }
    dpramUpdated(offset, value);
  };
  ctrl.readDelayMicroseconds = usbPacketMicros(8); // EP0's packets (our OUT packets pass their own)
  const sio = mcu.sio; // a spin lock taken: stdio_usb's mutex (bytes read or written), TinyUSB's
  const sioRead = sio.readUint32.bind(sio); // critical sections: the board works, it is not waiting
  sio.readUint32 = (offset) => {
    if (offset >= SIO_SPINLOCK0 && offset <= SIO_SPINLOCK31) emptyPolls = 0;
    return sioRead(offset);
  };
  const timer = mcu.peripherals[0x40054];
  const timerRead = timer.readUint32.bind(timer);
  timer.readUint32 = (offset) => {
    if (offset === TIMERAWL || offset === TIMELR) emptyPolls++;
    return timerRead(offset);
  };
  return { ctrl, cdc };
})() : null;

// ---- flat profile (--prof FILE: lines "start end name", hex addresses, sorted by start) -----------
// Every instruction's cycles go to the function whose [start, end) holds its PC (interrupt handlers
// are functions of their own, so nothing is counted twice); "other" takes what no range holds.  With
// --trace a "prof name=cycles,..." line of the running totals follows every "tx" line.
const profRanges = args.prof ? readFileSync(args.prof, 'utf8').trim().split('\n')
  .map((l) => l.split(' ')).map(([a, b, n]) => [parseInt(a, 16), parseInt(b, 16), n]) : [];
const profNames = [...profRanges.map((r) => r[2]), 'other'];
const profCycles = args.prof ? new Float64Array(profNames.length) : null;
const profOther = new Map();
function profIndex(pc) {
  let lo = 0, hi = profRanges.length - 1;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (pc < profRanges[mid][0]) hi = mid - 1;
    else if (pc >= profRanges[mid][1]) lo = mid + 1;
    else return mid;
  }
  return profRanges.length;
}

// ---- function cycle counts (--fn) ------------------------------------------------------------------
const fnAt = new Map(args.fn.map(([n, a]) => [a, n]));
const open = []; // [name, startCycles, returnPC]

// ---- the execution loop ----------------------------------------------------------------------------
let frozen = false; // waiting for the host: no run() scheduled
let frozenSince = 0;
let wallTimer = null;
const t0 = performance.now();

function flushOut() {
  if (outBuf.length) {
    process.stdout.write(Buffer.from(outBuf));
    outBuf = [];
  }
}

function finish(code) {
  flushOut();
  Object.assign(stats, { cycles: core.cycles, nanos: clock.nanos, wall_ms: performance.now() - t0,
    clk_sys: mcu.clkSys, fw_baud: fwBaud });
  process.stderr.write(`stats ${JSON.stringify(stats)}\n`);
  process.exit(code); // stdout and stderr on pipes are synchronous on Linux: nothing is lost
}

function run() {
  const until = performance.now() + 10;
  const profiling = fnAt.size > 0;
  for (;;) {
    for (let i = 0; i < 20000; i++) {
      if (core.waiting) { // WFI/WFE: on to the next alarm
        const dn = clock.nanosToNextAlarm;
        if (!(dn > 0 && Number.isFinite(dn))) { emptyPolls = idlePolls; break; }
        clock.tick(dn);
        stats.skipped_nanos += dn;
        continue;
      }
      if (profiling) {
        const pc = core.PC;
        const name = fnAt.get(pc);
        if (name !== undefined) open.push([name, core.cycles, (core.LR & ~1) >>> 0]);
        else if (open.length && pc === open[open.length - 1][2]) {
          const [n, c0] = open.pop();
          trace?.(`fn ${n} ${core.cycles - c0}`);
        }
      }
      const pc0 = profCycles ? core.PC : 0;
      const cyc = core.executeInstruction();
      if (profCycles) {
        const i = profIndex(pc0);
        profCycles[i] += cyc;
        if (i === profRanges.length) { // no symbol: by 4 KB region (boot ROM, SDK code without size)
          const r = `other@${(pc0 >>> 12 << 12).toString(16)}`;
          profOther.set(r, (profOther.get(r) || 0) + cyc);
        }
      }
      clock.tick(cyc * 1e9 / mcu.clkSys);
      if (emptyPolls >= idlePolls) break;
    }
    if (emptyPolls >= idlePolls) {
      emptyPolls = 0;
      // the host has nothing more for the board now (USB: and the board's OUT request waits for it)
      const hostIdle = rxPending === 0 && (usb === null || outPending > 0);
      if (usb ? usbBusy() : rxInFlight || txInFlight) { // bytes due on the wire: jump to the next one
        const dn = clock.nanosToNextAlarm;
        if (dn > 0 && Number.isFinite(dn)) { clock.tick(dn); stats.skipped_nanos += dn; }
      } else if (!hostIdle) { // USB: stdin's bytes wait for the device to arm its OUT endpoint
        // (it reads its RX FIFO first, or is not configured yet): it runs on
      } else if (advanceDue()) { // a layer close, after the bytes it follows
        if (stats.tx_frames === advanceTx) { // the board still waits in the layer that was closed
          clock.tick(advanceNanos);
          stats.skipped_nanos += advanceNanos;
          stats.advances++;
        }
        advanceNanos = 0;
      } else { // waiting for the host
        flushOut();
        if (stdinEnded) return finish(0);
        frozen = true;
        frozenSince = performance.now();
        if (args.idle === 'wall') wallTimer = setTimeout(resume, 2);
        return; // resume() goes on: stdin's data, its end, or the wall timer
      }
    }
    if (performance.now() > until) break;
  }
  flushOut();
  setImmediate(run);
}

function resume() {
  if (!frozen) return;
  frozen = false;
  if (wallTimer !== null) { clearTimeout(wallTimer); wallTimer = null; }
  const wall = performance.now() - frozenSince;
  stats.frozen_ms += wall;
  const dn = (args.idle === 'wall' ? wall * 1e6 : 0);
  if (dn > 0) {
    clock.tick(dn);
    stats.skipped_nanos += dn;
  }
  startRx();
  setImmediate(run);
}

process.stdin.on('data', (chunk) => {
  rxQueue.push(chunk); rxPending += chunk.length; stats.rx_bytes += chunk.length;
  // a frozen board's clock first catches up with the wall time it waited (--idle wall), then the
  // bytes go on the wire: they were written now, so they must not arrive during the wait
  if (frozen) resume(); else startRx();
});
process.stdin.on('end', () => { stdinEnded = true; resume(); });
process.on('SIGTERM', () => finish(0));
// "advance MS [AFTER]": applied when the board next waits with the first AFTER input bytes all
// delivered (the host wrote them before it closed the layer: they are on the wire, not lost)
let advanceNanos = 0;
let advanceAfter = 0;
let advanceTx = 0;
function advanceDue() { return advanceNanos > 0 && rxDelivered >= advanceAfter; }
if (args.controlFd >= 0) {
  let text = '';
  // a libuv pipe, not fs.createReadStream: a thread blocked in read() would hold process.exit
  new Socket({ fd: args.controlFd, readable: true, writable: false }).on('data', (chunk) => {
    text += chunk.toString();
    let nl;
    while ((nl = text.indexOf('\n')) >= 0) {
      const [cmd, ms, after, txFrames] = text.slice(0, nl).trim().split(/\s+/);
      text = text.slice(nl + 1);
      if (cmd === 'advance' && Number(ms) > 0) {
        advanceNanos = Number(ms) * 1e6; // a later close supersedes an earlier one
        advanceAfter = Number(after) || 0;
        advanceTx = Number(txFrames) || 0;
        if (advanceDue()) resume();
      }
    }
  }).on('error', () => {});
}
setImmediate(run);

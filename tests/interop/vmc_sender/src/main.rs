//! A VMC performer for motionwords' interop test, written against the `vmc` crate.
//!
//! Usage: `vmc_sender FRAMES_FILE HOST:PORT [--plain] [--interval-ms MS]`
//!
//! FRAMES_FILE is plain text, one record per line, fields separated by spaces:
//!
//! ```text
//! frame T                          starts a frame; T = seconds (sent as /VMC/Ext/T)
//! root PX PY PZ QX QY QZ QW        /VMC/Ext/Root/Pos of the current frame
//! bone NAME PX PY PZ QX QY QZ QW   /VMC/Ext/Bone/Pos (Unity HumanBodyBones name, local transform)
//! ```
//!
//! Lines starting with `#` are ignored. By default every frame goes out as one OSC bundle
//! (root, bones, then time), built from the crate's message types with its re-exported
//! `rosc`; with `--plain` every message is its own datagram (for receivers' non-bundled path).
//! `--interval-ms` paces the frames (default 0: as fast as the socket takes them).

use std::{env, fs, process::ExitCode, thread, time::Duration};

use vmc::rosc::{OscBundle, OscTime};
use vmc::{BoneTransform, IntoOSCPacket, Message, Quat, RootTransform, Time, Vec3};

struct Frame {
	t: f32,
	messages: Vec<Message>,
}

fn numbers(fields: &[&str], line_no: usize) -> Result<Vec<f32>, String> {
	fields
		.iter()
		.map(|f| f.parse::<f32>().map_err(|e| format!("line {line_no}: {f:?} is not a number: {e}")))
		.collect()
}

fn transform(values: &[f32]) -> (Vec3, Quat) {
	(Vec3::new(values[0], values[1], values[2]), Quat::from_xyzw(values[3], values[4], values[5], values[6]))
}

fn read_frames(text: &str) -> Result<Vec<Frame>, String> {
	let mut frames: Vec<Frame> = Vec::new();
	for (i, line) in text.lines().enumerate() {
		let line_no = i + 1;
		let fields: Vec<&str> = line.split_whitespace().collect();
		match fields.as_slice() {
			[] => {}
			[first, ..] if first.starts_with('#') => {}
			["frame", t] => frames.push(Frame { t: numbers(&[t], line_no)?[0], messages: Vec::new() }),
			["root", rest @ ..] if rest.len() == 7 => {
				let (p, q) = transform(&numbers(rest, line_no)?);
				let frame = frames.last_mut().ok_or(format!("line {line_no}: root before any frame"))?;
				frame.messages.push(RootTransform::new(p, q).into());
			}
			["bone", name, rest @ ..] if rest.len() == 7 => {
				let (p, q) = transform(&numbers(rest, line_no)?);
				let frame = frames.last_mut().ok_or(format!("line {line_no}: bone before any frame"))?;
				frame.messages.push(BoneTransform::new(name, p, q).into());
			}
			_ => return Err(format!("line {line_no}: cannot read {line:?}")),
		}
	}
	Ok(frames)
}

async fn send_all(frames: Vec<Frame>, target: &str, plain: bool, interval: Duration) -> vmc::Result<usize> {
	// The crate's own performer: binds 127.0.0.1:0 and connects to the target.
	let socket = vmc::performer!(target).await?;
	let mut n_datagrams = 0;
	for frame in frames {
		let mut messages = frame.messages;
		messages.push(Time::new(frame.t).into());
		if plain {
			for message in messages {
				socket.send(message).await?;
				n_datagrams += 1;
			}
		} else {
			// OSC time tag 1 = "immediately".
			let content = messages.into_iter().map(IntoOSCPacket::into_osc_packet).collect();
			let bundle = OscBundle { timetag: OscTime { seconds: 0, fractional: 1 }, content };
			socket.send(bundle).await?;
			n_datagrams += 1;
		}
		// Pacing, so a burst does not overrun the receiver's socket buffer (a rate, not a
		// synchronisation: the runtime has nothing else to do meanwhile).
		if !interval.is_zero() {
			thread::sleep(interval);
		}
	}
	Ok(n_datagrams)
}

fn main() -> ExitCode {
	let args: Vec<String> = env::args().skip(1).collect();
	let mut plain = false;
	let mut interval_ms: u64 = 0;
	let mut positional: Vec<&String> = Vec::new();
	let mut rest = args.iter();
	while let Some(arg) = rest.next() {
		match arg.as_str() {
			"--plain" => plain = true,
			"--interval-ms" => match rest.next().map(|v| v.parse::<u64>()) {
				Some(Ok(ms)) => interval_ms = ms,
				_ => positional.clear(),
			},
			_ => positional.push(arg),
		}
	}
	if positional.len() != 2 {
		eprintln!("usage: vmc_sender FRAMES_FILE HOST:PORT [--plain] [--interval-ms MS]");
		return ExitCode::from(2);
	}
	let text = match fs::read_to_string(positional[0]) {
		Ok(text) => text,
		Err(e) => {
			eprintln!("vmc_sender: cannot read {}: {e}", positional[0]);
			return ExitCode::from(2);
		}
	};
	let frames = match read_frames(&text) {
		Ok(frames) => frames,
		Err(e) => {
			eprintln!("vmc_sender: {}: {e}", positional[0]);
			return ExitCode::from(2);
		}
	};
	let n_frames = frames.len();
	let runtime = tokio::runtime::Builder::new_current_thread().enable_io().build().expect("tokio runtime");
	match runtime.block_on(send_all(frames, positional[1], plain, Duration::from_millis(interval_ms))) {
		Ok(n) => {
			println!("sent {n_frames} frames in {n} datagrams to {}", positional[1]);
			ExitCode::SUCCESS
		}
		Err(e) => {
			eprintln!("vmc_sender: sending to {} failed: {e}", positional[1]);
			ExitCode::from(1)
		}
	}
}

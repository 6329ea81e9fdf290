//! A run's frames put in place on a thread of their own. The main thread writes each file
//! under a temporary name (it needs the state only for that); the fsyncs and renames, about
//! half of a frame's output time, then overlap the next frame's computation.
//!
//! Frames go into place in the order they were sent, each one's files, then its stats
//! line, then its checkpoint: a checkpoint never names a frame whose files are missing. A
//! killed run leaves temporaries behind, which the next start removes
//! (`OutputDir::remove_temporaries`), and a checkpoint no newer than its last whole frame.

use crate::atomic::Temporary;
use crate::{FrameStats, IoError, StatsWriter};
use std::sync::mpsc;
use std::thread::JoinHandle;

/// One frame's output, written and waiting to be put in place.
pub struct FrameOutput {
    pub frame: u32,
    pub files: Vec<Temporary>,
    pub stats: FrameStats,
    pub checkpoint: Option<Temporary>,
}

/// What is in place.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Published {
    /// Frames `1..=frames` have their files and stats lines.
    pub frames: u32,
    /// The frame of the checkpoint in place, if it is this run's.
    pub checkpoint: Option<u32>,
}

/// A frame that could not be put in place, and what was in place before it. Nothing
/// sent after it is published.
#[derive(Debug)]
pub struct PublishFailure {
    pub error: IoError,
    pub published: Published,
}

/// `Err(None)`: skipped after an earlier failure.
type Outcome = Result<Published, Option<IoError>>;

pub struct Publisher {
    jobs: Option<mpsc::SyncSender<FrameOutput>>,
    done: mpsc::Receiver<Outcome>,
    thread: Option<JoinHandle<()>>,
    /// Sent and not yet reported back.
    pending: usize,
    last: Published,
    failed: Option<IoError>,
}

impl Publisher {
    /// Starts the thread. `start` is what is in place already (a resumed run's frames);
    /// `waiting` frames may queue behind the one being published before `send` blocks
    /// (their files are on disk, not in memory). Fails only when no thread can be started.
    pub fn new(mut stats: StatsWriter, start: Published, waiting: usize) -> std::io::Result<Self> {
        let (jobs, rx) = mpsc::sync_channel::<FrameOutput>(waiting);
        let (tx, done) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("publish".into())
            .spawn(move || {
                let mut published = start;
                let mut broken = false;
                for out in rx {
                    let outcome = if broken {
                        Err(None)
                    } else {
                        publish(out, &mut stats, &mut published).map_err(Some)
                    };
                    broken |= outcome.is_err();
                    if tx.send(outcome.map(|()| published)).is_err() {
                        break;
                    }
                }
            })?;
        Ok(Self {
            jobs: Some(jobs),
            done,
            thread: Some(thread),
            pending: 0,
            last: start,
            failed: None,
        })
    }

    /// Queues a frame; blocks while the queue is full. Fails with the first frame that
    /// could not be put in place, if any has failed so far.
    pub fn send(&mut self, out: FrameOutput) -> Result<(), PublishFailure> {
        while let Ok(outcome) = self.done.try_recv() {
            self.absorb(outcome);
        }
        self.check()?;
        let jobs = self.jobs.as_ref().expect("the queue is open until drop");
        if jobs.send(out).is_err() {
            // The thread has gone: only a panic there ends it early.
            return Err(self.gone());
        }
        self.pending += 1;
        Ok(())
    }

    /// Waits until every frame sent is in place; says what is.
    pub fn flush(&mut self) -> Result<Published, PublishFailure> {
        while self.pending > 0 {
            match self.done.recv() {
                Ok(outcome) => self.absorb(outcome),
                Err(_) => return Err(self.gone()),
            }
        }
        self.check()?;
        Ok(self.last)
    }

    fn absorb(&mut self, outcome: Outcome) {
        self.pending -= 1;
        match outcome {
            Ok(p) => self.last = p,
            Err(Some(e)) if self.failed.is_none() => self.failed = Some(e),
            Err(_) => {}
        }
    }

    fn check(&mut self) -> Result<(), PublishFailure> {
        match self.failed.take() {
            Some(error) => Err(PublishFailure {
                error,
                published: self.last,
            }),
            None => Ok(()),
        }
    }

    fn gone(&mut self) -> PublishFailure {
        self.pending = 0;
        let why = std::io::Error::other("the output thread stopped");
        PublishFailure {
            error: IoError::new("write the frames to", std::path::Path::new("."), why),
            published: self.last,
        }
    }
}

impl Drop for Publisher {
    /// Whatever was sent is published (or, after a failure, removed) before this returns.
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn publish(
    out: FrameOutput,
    stats: &mut StatsWriter,
    published: &mut Published,
) -> Result<(), IoError> {
    let FrameOutput {
        frame,
        files,
        stats: line,
        checkpoint,
    } = out;
    for f in files {
        f.publish()?;
    }
    stats.append(&line)?;
    published.frames = frame;
    if let Some(c) = checkpoint {
        c.publish()?;
        published.checkpoint = Some(frame);
    }
    Ok(())
}

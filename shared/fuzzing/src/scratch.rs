//! A per-process scratch file for the parsers that read a path (memory maps, buffered
//! readers): each input is written there first, in a private directory this process made.

use std::cell::RefCell;
use std::path::PathBuf;

use flowssc_stage::RunDir;

thread_local! {
    static DIR: RefCell<Option<RunDir>> = const { RefCell::new(None) };
}

/// Writes `bytes` to this thread's scratch file called `name` and returns its path.
pub fn file_with(name: &str, bytes: &[u8]) -> PathBuf {
    DIR.with(|dir| {
        let mut dir = dir.borrow_mut();
        let dir = dir.get_or_insert_with(|| {
            RunDir::create("fuzz").expect("cannot create the fuzz scratch directory")
        });
        let path = dir.path().join(name);
        std::fs::write(&path, bytes).expect("cannot write the fuzz scratch file");
        path
    })
}

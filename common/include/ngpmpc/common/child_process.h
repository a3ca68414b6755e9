#pragma once
// A program started as a separate process: fork and exec, its output to a log file, signals,
// bounded waits, and a stop that asks first (SIGTERM) and insists after a grace period
// (SIGKILL). Used by `ngpmpc demo` to run the server, bridge and robot, and by the tests that
// need separate processes.

#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

namespace ngpmpc {

class ChildProcess {
 public:
  /// `destructor_grace_s`: on destruction, SIGTERM and this long to exit before SIGKILL (0:
  /// SIGKILL at once). `own_group`: the child leads its own process group, so that a Ctrl-C on
  /// the terminal reaches only the parent, which then stops its children in order.
  /// `niceness`: added to the child's nice value (19: runs only on otherwise idle CPU).
  ChildProcess(const std::vector<std::string>& argv, const std::string& log_path,
               double destructor_grace_s = 0, bool own_group = false, int niceness = 0)
      : log_path_(log_path), destructor_grace_s_(destructor_grace_s) {
    pid_ = fork();
    if (pid_ < 0)
      throw std::runtime_error(argv.empty() ? "fork failed" : argv[0] + ": fork failed");
    if (pid_ == 0) {
      if (own_group) setpgid(0, 0);
      if (niceness != 0) {
        errno = 0;
        if (::nice(niceness) == -1 && errno != 0) _exit(126);
      }
      const int fd = ::open(log_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
      if (fd >= 0) {
        dup2(fd, 1);
        dup2(fd, 2);
      }
      std::vector<char*> args;
      for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
      args.push_back(nullptr);
      execv(args[0], args.data());
      _exit(127);
    }
  }
  ~ChildProcess() { stop(destructor_grace_s_); }
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  pid_t pid() const { return pid_; }
  bool running() const { return pid_ > 0 && !exited_; }
  void signal(int sig) { ::kill(pid_, sig); }
  /// Exit status (or 128 + signal), or -1 when still running after `timeout_s`.
  int wait(double timeout_s) {
    if (exited_ || pid_ <= 0) return status_;
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
    for (;;) {
      int st = 0;
      const pid_t r = waitpid(pid_, &st, WNOHANG);
      if (r == pid_) {
        exited_ = true;
        status_ = WIFEXITED(st) ? WEXITSTATUS(st) : 128 + WTERMSIG(st);
        return status_;
      }
      if (std::chrono::steady_clock::now() > end) return -1;
      std::this_thread::sleep_for(std::chrono::milliseconds(5));
    }
  }
  /// SIGTERM, up to grace_s to exit, then SIGKILL; returns the exit status.
  int stop(double grace_s) {
    if (!running()) return status_;
    if (grace_s > 0) {
      signal(SIGTERM);
      if (wait(grace_s) >= 0) return status_;
    }
    signal(SIGKILL);
    return wait(10.0);
  }
  const std::string& logPath() const { return log_path_; }
  std::string log() const {
    std::ifstream in(log_path_);
    std::stringstream ss;
    ss << in.rdbuf();
    return ss.str();
  }

 private:
  std::string log_path_;
  double destructor_grace_s_ = 0;
  pid_t pid_ = -1;
  bool exited_ = false;
  int status_ = -1;
};

}  // namespace ngpmpc

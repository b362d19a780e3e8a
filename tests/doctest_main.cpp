// The main of every doctest executable that vx_add_doctest registers (tests/CMakeLists.txt).
// CTest runs each TEST_CASE as a test of its own (--test-case=NAME, found by
// doctest_discover_tests at build time); a NAME that matched no case would pass having checked
// nothing, so a filtered run that selects no case fails here.
#define DOCTEST_CONFIG_IMPLEMENT
#include <doctest/doctest.h>

#include <cstdio>
#include <cstring>

namespace {

/// Remembers how many cases the run's filters selected (doctest reports it at the end).
struct SelectedCases : doctest::IReporter {
    static inline bool ran = false;
    static inline unsigned selected = 0;

    explicit SelectedCases(const doctest::ContextOptions&) {}
    void report_query(const doctest::QueryData&) override {}
    void test_run_start() override {}
    void test_run_end(const doctest::TestRunStats& stats) override
    {
        ran = true;
        selected = stats.numTestCasesPassingFilters;
    }
    void test_case_start(const doctest::TestCaseData&) override {}
    void test_case_reenter(const doctest::TestCaseData&) override {}
    void test_case_end(const doctest::CurrentTestCaseStats&) override {}
    void test_case_exception(const doctest::TestCaseException&) override {}
    void subcase_start(const doctest::SubcaseSignature&) override {}
    void subcase_end() override {}
    void log_assert(const doctest::AssertData&) override {}
    void log_message(const doctest::MessageData&) override {}
    void test_case_skipped(const doctest::TestCaseData&) override {}
};

DOCTEST_REGISTER_LISTENER("selected_cases", 1, SelectedCases);

} // namespace

int main(int argc, char** argv)
{
    doctest::Context context(argc, argv);
    const int result = context.run();
    bool filtered = false;
    for (int i = 1; i < argc; ++i)
        filtered = filtered || std::strncmp(argv[i], "--test-case=", 12) == 0 || std::strncmp(argv[i], "-tc=", 4) == 0;
    if (filtered && SelectedCases::ran && SelectedCases::selected == 0) {
        std::fprintf(stderr, "no test case matches the --test-case filter\n");
        return 1;
    }
    return result;
}
